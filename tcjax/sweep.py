"""Run every point of an experiment's ``sweep()`` as its own training job, then tabulate.

    python -m tcjax.sweep --config=experiments/demo.py --workdir=work/demo_sweep [--jobs=2] \
        [-- --config.data.worker_count=2]

Each point is ``python -m tcjax.main`` with the point's overrides, in its own workdir
``<workdir>/<point name>`` (its log in ``job.log`` there). Jobs resume like any training run, so
rerunning a sweep finishes what an interrupted one left. Arguments after ``--`` go to every job.
The summary, sorted by the final stage's validation MPJPE, is ``<workdir>/sweep.md`` and
``sweep.csv``; failed points are listed last with their exit status.
"""

from __future__ import annotations

import concurrent.futures
import csv
import hashlib
import importlib.util
import io
import json
import re
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from absl import app, flags

from tcjax.util import files

_CONFIG = flags.DEFINE_string("config", None, "Experiment file, e.g. experiments/demo.py[:arg].")
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory holding one workdir per sweep point.")
_JOBS = flags.DEFINE_integer("jobs", 1, "How many points train at the same time.")
flags.mark_flags_as_required(["config", "workdir"])

_MAX_NAME = 80


def load_experiment(config: str) -> tuple[Any, str | None]:
    """The experiment module of ``path[:arg]`` and its ``arg`` (None without a colon)."""
    path, _, arg = config.partition(":")
    spec = importlib.util.spec_from_file_location(Path(path).stem, path)
    if spec is None or not Path(path).is_file():
        raise FileNotFoundError(f"config: no experiment file {path!r}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, (arg or None)


def format_value(value: Any, *, nested: bool = False) -> str:
    """A value as config_flags parses it back: tuples as Python literals, ``(8, 16)`` or
    ``('pvh', 'lstm')`` (strings inside quoted), the rest by ``str``."""
    if isinstance(value, tuple | list):
        inner = ", ".join(format_value(v, nested=True) for v in value)
        return f"({inner},)" if len(value) == 1 else f"({inner})"
    return repr(value) if nested and isinstance(value, str) else str(value)


def point_name(overrides: Mapping[str, Any]) -> str:
    """A readable, filesystem-safe name for one point, e.g.
    ``pvh.model.conv_features=8-16-16-16,pvh.train.learning_rate=0.0003``."""
    def short(value: Any) -> str:
        return "-".join(map(short, value)) if isinstance(value, tuple | list) else str(value)

    text = ",".join(f"{k}={short(v)}" for k, v in sorted(overrides.items())) or "default"
    name = re.sub(r"[^A-Za-z0-9._=,-]+", "_", text)
    if len(name) > _MAX_NAME:
        name = name[: _MAX_NAME - 9] + "-" + hashlib.sha1(text.encode()).hexdigest()[:8]
    return name


def expand(config: str) -> list[dict[str, Any]]:
    """The experiment's sweep points, each checked against its config (unknown keys raise)."""
    module, arg = load_experiment(config)
    base = module.get_config(arg)
    points = [dict(p) for p in module.sweep()]
    for point in points:
        for key in point:
            node = base
            for part in key.split("."):
                if not hasattr(node, "keys") or part not in node:
                    raise KeyError(f"sweep point {point}: {key!r} is not a key of {config}")
                node = node[part]
    names = [point_name(p) for p in points]
    if len(set(names)) != len(names):
        raise ValueError(f"sweep: two points share a name in {names}")
    return points


def job_command(config: str, workdir: Path, overrides: Mapping[str, Any],
                extra: Sequence[str] = ()) -> list[str]:
    """The ``tcjax.main`` command line of one point."""
    return [sys.executable, "-m", "tcjax.main", f"--config={config}", f"--workdir={workdir}",
            *(f"--config.{k}={format_value(v)}" for k, v in overrides.items()), *extra]


def run_job(command: Sequence[str], log_path: Path) -> int:
    """Runs one job with its output in ``log_path``; returns its exit status."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("a") as log:
        return subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, check=False).returncode


def summarize(workdir: Path, points: Sequence[Mapping[str, Any]],
              status: Mapping[str, int]) -> list[dict[str, Any]]:
    """One row per point: its name, overrides, exit status and per-stage validation MPJPE (mm),
    sorted by the final stage's MPJPE; points without a result come last."""
    rows = []
    for point in points:
        name = point_name(point)
        row: dict[str, Any] = {"point": name, **{k: format_value(v) for k, v in point.items()},
                               "status": status.get(name), "val_mpjpe_mm": None}
        summary_path = workdir / name / "summary.json"
        try:
            summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        except ValueError:  # cut short by a killed job: the point has no result
            summary = {}
        if summary:
            row["val_mpjpe_mm"] = summary.get("val_mpjpe_mm")
            for stage, result in summary.get("stages", {}).items():
                row[f"{stage}_mm"] = result.get("val_mpjpe_mm")
        rows.append(row)
    return sorted(rows, key=lambda r: (r["val_mpjpe_mm"] is None, r["val_mpjpe_mm"] or 0.0))


def _cell(value: Any) -> str:
    return "" if value is None else f"{value:.1f}" if isinstance(value, float) else str(value)


def write_tables(rows: Sequence[Mapping[str, Any]], workdir: Path) -> tuple[Path, Path]:
    """``sweep.md`` and ``sweep.csv`` in ``workdir``, columns in first-seen order."""
    columns = list(dict.fromkeys(k for row in rows for k in row))
    md, csv_path = workdir / "sweep.md", workdir / "sweep.csv"
    lines = ["| " + " | ".join(columns) + " |", "|" + " --- |" * len(columns)]
    lines += ["| " + " | ".join(_cell(row.get(c)) for c in columns) + " |" for row in rows]
    files.write_text(md, "\n".join(lines) + "\n")
    buf = io.StringIO(newline="")
    writer = csv.DictWriter(buf, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    files.write_text(csv_path, buf.getvalue())
    return md, csv_path


def run_sweep(config: str, workdir: Path, jobs: int = 1, extra: Sequence[str] = ()) -> Path:
    """Runs every point (``jobs`` at a time), writes the tables; returns the markdown's path."""
    points = expand(config)
    workdir.mkdir(parents=True, exist_ok=True)
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {
            point_name(p): pool.submit(run_job,
                                       job_command(config, workdir / point_name(p), p, extra),
                                       workdir / point_name(p) / "job.log")
            for p in points
        }
        status = {name: future.result() for name, future in futures.items()}
    md, _ = write_tables(summarize(workdir, points, status), workdir)
    return md


def main(argv: list[str]) -> None:
    extra = argv[1:]
    md = run_sweep(_CONFIG.value, Path(_WORKDIR.value), _JOBS.value, extra)
    print(md.read_text())
    print(f"summary: {md} and {md.with_suffix('.csv')}")


if __name__ == "__main__":
    app.run(main)
