"""``docs/results.md`` and the README's demo table, written by one command from the runs' files.

    python -m tcjax.evaluation.results_doc stamp --results=results/demo --workdir=work/demo \
        [--evaluation_started=<unix s>] [--wall_s=<s> --wall_of="make demo"]
    python -m tcjax.evaluation.results_doc stamp --bench=results/bench.json
    python -m tcjax.evaluation.results_doc record --all     (or --results=results/demo)
    python -m tcjax.evaluation.results_doc render

Three steps, each a pure function below with a thin command around it:

``stamp`` writes ``<results>/run.json`` beside what ``tcjax.evaluate`` wrote: the commit
(``git rev-parse HEAD``, and whether tracked files differed from it), the machine (CPU model,
cores, memory, OS, Python and JAX versions), the date (UTC), the SHA-256 of ``metrics.json`` and
``claims.json`` (so that a stamp is never paired with another evaluation's files), and wall
times in seconds: ``training`` from the workdir's file times (``fingerprint.json``, written
before the first run trains, to the last ``predictions/*.npz``, written after the last),
``evaluation`` from ``--evaluation_started`` to ``metrics.json``'s time (``tcjax.evaluate``
writes it last), and ``total`` as the caller measured it (``--wall_s``; ``make demo`` counts
from its own start, the install included). A time that cannot be read is ``null`` with a note
saying why. ``--bench`` stamps ``results/bench.json`` (``make bench``) into
``results/bench.run.json`` the same way, without wall times.

``record`` copies one experiment's ``metrics.json``, ``claims.json`` and ``run.json`` (and the
frame counts of ``extra_metrics.json``) into one kept record, ``docs/results/<experiment>.json``
(``<experiment>``: the results folder's path under ``results/``, e.g. ``demo`` or
``cameras/seen_cameras``). Each run of an experiment overwrites its record; git keeps the
earlier ones. ``--all`` records every ``results/**/`` holding ``metrics.json`` and a stamp of
it, and ``results/bench.json`` when it is stamped.

``render`` writes ``docs/results.md`` from every record (per experiment: its stamp, its table as
``tcjax.evaluation.tables`` formats it, which mean the table's mean column is, and the claims
with their intervals and verdicts; the benchmarks' headline numbers), and fills the README's
block between ``README_BEGIN`` and ``README_END`` with four rows of the demo's Table 3
(``README_ROWS``) and its wall time. Nothing is written unless everything could be rendered: a
missing record or missing markers is a FileNotFoundError / ValueError naming the file.
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import importlib.metadata
import json
import math
import os
import platform
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tcjax.evaluation import tables
from tcjax.util import files

STAMP_NAME = "run.json"
"""The stamp's file name inside a results folder."""
BENCH_STAMP_SUFFIX = ".run.json"
"""``results/bench.json`` is stamped into ``results/bench.run.json``."""
RECORDED_FILES: tuple[str, ...] = ("metrics.json", "claims.json")
"""The evaluation's files a stamp vouches for (by SHA-256) and a record copies."""
BENCH_RECORD = "bench"
"""The record name of ``results/bench.json`` (``docs/results/bench.json``); no experiment may
take it."""

RESULTS_ROOT = Path("results")
RECORDS_DIR = Path("docs/results")
RESULTS_MD = Path("docs/results.md")
README = Path("README.md")
DEMO_RECORD = "demo"
"""The record the README's block shows (``make demo``'s ``results/demo``)."""

README_BEGIN = "<!-- results:demo:begin -->"
README_END = "<!-- results:demo:end -->"
README_ROWS: tuple[str, ...] = ("pvh", "imu", "fused", "mean_pose")
"""The demo's rows in the README (those present): each stream of the paper at its start, its
fusion, and the floor of no learning."""

COMMAND = "make results-doc"
"""What to run to write the two documents again (``record --all``, then ``render``)."""

MEAN_NOTES: Mapping[str, str] = {
    "table3": ("*mean*: MPJPE over every scored test frame of the table, each frame weighing "
               "the same, so a longer take weighs more (`tcjax.evaluation.tables.paper_table`)."),
    "table2": ("*Mean*: the mean of the action columns that have frames, each action weighing "
               "the same, as the paper's mean is (`tcjax.evaluation.table2.action_table`)."),
}
"""Which mean each table's last column shows."""


# --- stamp ---------------------------------------------------------------------------------------


def _utc(seconds: float) -> str:
    """``seconds`` since the epoch as ISO 8601 UTC to the second, ``2026-05-01T12:00:00Z``."""
    return dt.datetime.fromtimestamp(seconds, dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def sha256(path: Path) -> str:
    """Hex SHA-256 of the bytes of ``path``."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def commit_info(repo: Path = Path(".")) -> dict[str, Any]:
    """``{"sha", "dirty", "changed"}`` of the git checkout holding ``repo``: HEAD's commit,
    whether tracked files differ from it (untracked files do not count), and up to 20 of the
    differing paths; ``{"sha": None, "note": why}`` outside a checkout or without git."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True,
                              text=True).stdout

    try:
        sha = git("rev-parse", "HEAD").strip()
        changed = [line[3:] for line in git("status", "--porcelain", "--untracked-files=no")
                   .splitlines() if line.strip()]
    except (OSError, subprocess.CalledProcessError) as e:
        detail = e.stderr.strip() if isinstance(e, subprocess.CalledProcessError) else str(e)
        return {"sha": None, "dirty": None, "note": f"no git commit read in {repo}: {detail}"}
    return {"sha": sha, "dirty": bool(changed), "changed_count": len(changed),
            "changed": changed[:20]}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and ":" in line:
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gib() -> float | None:
    try:
        return round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (AttributeError, ValueError, OSError):
        return None


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def machine_info() -> dict[str, Any]:
    """The machine this runs on: CPU model, cores (all, and those this process may use), memory
    (GiB), OS, Python's and JAX's versions, and the 1-minute load average (a busy machine's
    times are slower)."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "memory_gib": _memory_gib(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "jax": _version("jax"),
        "jaxlib": _version("jaxlib"),
        "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
    }


def training_wall_s(workdir: Path | None) -> tuple[float | None, str]:
    """Seconds from the workdir's ``fingerprint.json`` (written before its first run trains) to
    its last ``predictions/**/*.npz`` (written after its last), and how they were read; None with
    the reason when either file is missing. A workdir trained in several sittings spans the
    pauses between them too."""
    if workdir is None:
        return None, "not read: no --workdir"
    start, ends = workdir / "fingerprint.json", sorted((workdir / "predictions").rglob("*.npz"))
    if not start.is_file() or not ends:
        return None, f"not read: {workdir} has no fingerprint.json or no predictions/*.npz"
    seconds = max(p.stat().st_mtime for p in ends) - start.stat().st_mtime
    if seconds < 0:
        return None, f"not read: {start} is newer than the predictions (rewritten later)"
    return round(seconds, 1), (f"file times in {workdir}: fingerprint.json, written before the "
                               "first run, to the last predictions/*.npz, written after the last")


def stamp(results: Path, workdir: Path | None = None, wall_s: float | None = None,
          wall_of: str | None = None, evaluation_started: float | None = None,
          now: float | None = None, repo: Path = Path(".")) -> dict[str, Any]:
    """The stamp of one evaluation folder ``results`` (module docstring), not yet written.

    ``workdir``: the training's, for its wall time; ``wall_s``: the caller's total (seconds) and
    ``wall_of`` what it covers (``"make demo"``); ``evaluation_started``: when the evaluation
    began (seconds since the epoch); ``now``: the stamp's time (default the clock). Raises
    FileNotFoundError naming the files of ``RECORDED_FILES`` that ``results`` lacks, ValueError
    for a negative time."""
    results = Path(results)
    missing = [str(results / n) for n in RECORDED_FILES if not (results / n).is_file()]
    if missing:
        raise FileNotFoundError(f"stamp: {', '.join(missing)} not found: evaluate first "
                                "(python -m tcjax.evaluate --out=...)")
    for name, value in (("wall_s", wall_s), ("evaluation_started", evaluation_started)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise ValueError(f"stamp: --{name} must be a number of seconds >= 0, got {value}")
    evaluated = (results / "metrics.json").stat().st_mtime
    training, training_note = training_wall_s(None if workdir is None else Path(workdir))
    if evaluation_started is None:
        evaluation, evaluation_note = None, "not measured: no --evaluation_started"
    elif evaluated < evaluation_started:
        raise ValueError(f"stamp: --evaluation_started={evaluation_started} is after "
                         f"{results / 'metrics.json'} was written ({evaluated:.0f})")
    else:
        evaluation = round(evaluated - evaluation_started, 1)
        evaluation_note = ("from --evaluation_started to the time of metrics.json, which "
                           "tcjax.evaluate writes last")
    return {
        "date": _utc(dt.datetime.now(dt.UTC).timestamp() if now is None else now),
        "evaluated_at": _utc(evaluated),
        "commit": commit_info(repo),
        "machine": machine_info(),
        "wall_s": {"total": None if wall_s is None else round(float(wall_s), 1),
                   "training": training, "evaluation": evaluation},
        "wall_notes": {"total": (wall_of or "the caller's measure") if wall_s is not None
                       else "not given (--wall_s)",
                       "training": training_note, "evaluation": evaluation_note},
        "results": str(results),
        "workdir": None if workdir is None else str(workdir),
        "sha256": {n: sha256(results / n) for n in RECORDED_FILES},
    }


def bench_stamp(bench: Path, now: float | None = None, repo: Path = Path(".")
                ) -> dict[str, Any]:
    """The stamp of a ``make bench`` file: as ``stamp``'s, without wall times (each section of
    the file holds its own), ``written_at`` the file's time. FileNotFoundError naming it when
    it is missing."""
    bench = Path(bench)
    if not bench.is_file():
        raise FileNotFoundError(f"stamp: {bench} not found: run make bench first")
    return {
        "date": _utc(dt.datetime.now(dt.UTC).timestamp() if now is None else now),
        "written_at": _utc(bench.stat().st_mtime),
        "commit": commit_info(repo),
        "machine": machine_info(),
        "results": str(bench),
        "sha256": {bench.name: sha256(bench)},
    }


def bench_stamp_path(bench: Path) -> Path:
    """``results/bench.json`` → ``results/bench.run.json``."""
    return Path(bench).with_suffix(BENCH_STAMP_SUFFIX)


# --- record --------------------------------------------------------------------------------------


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: not found ({what})") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not JSON ({e})") from e


def _check_metrics(metrics: Any, path: Path) -> dict[str, dict[str, float | None]]:
    """``metrics.json`` as ``tables.write_tables`` writes it; ValueError naming ``path`` else."""
    if not isinstance(metrics, dict) or not metrics:
        raise ValueError(f"{path}: expected an object {{stream: {{column: mm}}}}")
    for stream, row in metrics.items():
        if stream not in tables.STREAMS:
            raise ValueError(f"{path}: unknown stream {stream!r}; expected some of "
                             f"{tables.STREAMS}")
        if not isinstance(row, dict) or not all(
                v is None or (isinstance(v, int | float) and not isinstance(v, bool))
                for v in row.values()):
            raise ValueError(f"{path}: {stream}: expected {{column: mm or null}}, got {row!r}")
    return metrics


def _check_stamp(run: Any, path: Path, sources: Mapping[str, Path]) -> dict[str, Any]:
    """The stamp at ``path``, when it vouches for the files ``sources`` ({name: path}) as they
    are now; ValueError naming both files else (the evaluation ran again, unstamped)."""
    if not isinstance(run, dict) or not isinstance(run.get("sha256"), dict):
        raise ValueError(f"{path}: not a stamp (no sha256 of the files it stamps)")
    for name, source in sources.items():
        if run["sha256"].get(name) != sha256(source):
            raise ValueError(f"{path} stamps another {name} than {source} (written again "
                             "since): stamp it again (python -m tcjax.evaluation.results_doc "
                             "stamp ...)")
    return run


def experiment_name(results: Path, results_root: Path = RESULTS_ROOT) -> str:
    """``results/cameras/seen_cameras`` → ``cameras/seen_cameras``; a folder outside
    ``results_root`` → its own name."""
    results = Path(results).resolve()
    try:
        return results.relative_to(Path(results_root).resolve()).as_posix()
    except ValueError:
        return results.name


def experiment_record(results: Path, name: str) -> dict[str, Any]:
    """The record of the stamped evaluation in ``results``: ``{"kind": "evaluation",
    "experiment", "run", "metrics", "claims", "frames"}`` (``frames``: ``extra_metrics.json``'s
    frame counts, seen subjects and cameras, None without it). FileNotFoundError or ValueError
    naming the file that is missing, unreadable, or not what its stamp vouches for."""
    results = Path(results)
    if name in ("", BENCH_RECORD) or name.startswith(("/", ".")) or ".." in name.split("/"):
        raise ValueError(f"record: {name!r} cannot name the record of {results}")
    sources = {n: results / n for n in RECORDED_FILES}
    run = _check_stamp(_read_json(results / STAMP_NAME, "the stamp: python -m "
                                  "tcjax.evaluation.results_doc stamp --results=" + str(results)),
                       results / STAMP_NAME, sources)
    metrics = _check_metrics(_read_json(sources["metrics.json"], "the evaluation's table"),
                             sources["metrics.json"])
    claims = _read_json(sources["claims.json"], "the evaluation's claims")
    if not isinstance(claims, dict) or not isinstance(claims.get("claims"), list):
        raise ValueError(f"{sources['claims.json']}: expected an object with a 'claims' list")
    extra_path = results / "extra_metrics.json"
    extra = _read_json(extra_path, "extra metrics") if extra_path.is_file() else None
    frames = None if not isinstance(extra, dict) else {
        k: extra.get(k) for k in ("frames", "seen_subjects", "cameras", "missing_streams")}
    return {"kind": "evaluation", "experiment": name, "run": run, "metrics": metrics,
            "claims": claims, "frames": frames}


def bench_record(bench: Path) -> dict[str, Any]:
    """The record of a stamped ``make bench`` file: ``{"kind": "bench", "run", "bench"}``."""
    bench = Path(bench)
    stamp_path = bench_stamp_path(bench)
    run = _check_stamp(_read_json(stamp_path, "the stamp: python -m "
                                  f"tcjax.evaluation.results_doc stamp --bench={bench}"),
                       stamp_path, {bench.name: bench})
    data = _read_json(bench, "make bench's results")
    if not isinstance(data, dict):
        raise ValueError(f"{bench}: expected an object {{section: values}}")
    return {"kind": "bench", "run": run, "bench": data}


def write_record(record: Mapping[str, Any], records_dir: Path = RECORDS_DIR) -> Path:
    """Writes ``record`` to ``<records_dir>/<experiment or bench>.json``; returns the path."""
    name = record["experiment"] if record["kind"] == "evaluation" else BENCH_RECORD
    return files.write_json(Path(records_dir) / f"{name}.json", dict(record))


def stamped_results(results_root: Path = RESULTS_ROOT) -> tuple[list[Path], list[str]]:
    """The folders under ``results_root`` holding ``metrics.json`` and a stamp, sorted; and a
    line for each one holding ``metrics.json`` without a stamp (left out)."""
    found, unstamped = [], []
    for metrics in sorted(Path(results_root).rglob("metrics.json")):
        folder = metrics.parent
        if not all((folder / n).is_file() for n in RECORDED_FILES):
            continue  # e.g. joints16/: a table of an evaluation, not an evaluation
        if (folder / STAMP_NAME).is_file():
            found.append(folder)
        else:
            unstamped.append(f"{folder}: no {STAMP_NAME} (stamp it, or evaluate with make eval)")
    return found, unstamped


# --- render --------------------------------------------------------------------------------------


def table_kind(metrics: Mapping[str, Mapping[str, Any]], path: Path | str) -> str:
    """``"table3"`` when every row has ``tables.COLUMNS``, ``"table2"`` for Table 2's
    columns; ValueError naming ``path`` else."""
    columns = {tuple(row) for row in metrics.values()}
    if columns == {tables.COLUMNS}:
        return "table3"
    from tcjax.evaluation import table2  # here, not above: it imports JAX

    if columns == {table2.COLUMNS}:
        return "table2"
    raise ValueError(f"{path}: metrics columns {sorted(columns)} are neither Table 3's "
                     f"{tables.COLUMNS} nor Table 2's")


def _as_table(metrics: Mapping[str, Mapping[str, float | None]]) -> tables.Table:
    return {s: {c: math.nan if v is None else float(v) for c, v in row.items()}
            for s, row in metrics.items()}


def format_metrics(metrics: Mapping[str, Mapping[str, float | None]], path: Path | str,
                   rows: Sequence[str] | None = None) -> str:
    """Markdown of a record's ``metrics`` as ``tables.format_table`` writes ``table.md`` (Table
    2 with its printed headers and the paper's rows), only ``rows`` when given."""
    kind = table_kind(metrics, path)
    shown = {s: r for s, r in metrics.items() if rows is None or s in rows}
    if kind == "table3":
        return tables.format_table(_as_table(shown))
    from tcjax.evaluation import table2

    return tables.format_table(_as_table(shown), table2.COLUMNS, table2.HEADERS, table2.PAPER)


def _mm(v: float | None) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.1f}"


def _interval(c: Mapping[str, Any], key: str) -> str:
    interval = c.get(key)
    if c.get("margin_mm") is None:
        return "–"
    if interval is None:
        return f"none: {c.get('takes')} take"
    return f"[{_mm(interval[0])}, {_mm(interval[1])}]"


def format_claims(claims: Mapping[str, Any]) -> str:
    """The claims as a Markdown table: both MPJPEs, the difference (baseline − stream) with the
    verdict's interval and the verdict, and, where ``claims.json`` has it, the percentile
    bootstrap's interval and verdict beside them (``n/a`` where a stream is missing)."""
    confidence = claims.get("confidence", 0.95)
    method = claims.get("interval", f"{confidence * 100:g} % percentile bootstrap of whole takes")
    head = (f"On {claims.get('on', '?')}: {claims.get('frames', '?')} frames in "
            f"{claims.get('takes', '?')} takes. Verdict interval: {method}.")
    bootstrap = any("bootstrap_interval_mm" in c for c in claims["claims"])
    if bootstrap:
        head += (f" Beside it: {claims.get('bootstrap_interval', 'the percentile bootstrap')}, "
                 f"{claims.get('resamples', '?')} resamples, seed {claims.get('seed', '?')}.")
    head += " The difference is baseline − stream; a claim holds or fails only when its "
    head += "interval excludes 0.\n"
    cols = ["claim", "stream vs baseline (mm)", "difference", "interval", "verdict"]
    if bootstrap:
        cols += ["bootstrap interval", "bootstrap verdict"]
    lines = ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    for c in claims["claims"]:
        cells = [c["claim"], f"{_mm(c.get('stream_mm'))} vs {_mm(c.get('baseline_mm'))}",
                 _mm(c.get("margin_mm")), _interval(c, "interval_mm"), c.get("verdict") or "n/a"]
        if bootstrap:
            cells += [_interval(c, "bootstrap_interval_mm"), c.get("bootstrap_verdict") or "n/a"]
        lines.append("| " + " | ".join(cells) + " |")
    return head + "\n" + "\n".join(lines) + "\n"


def format_duration(seconds: float | None) -> str:
    """``532.4`` → ``"8 min 52 s"``, ``18`` → ``"18 s"``, ``3725`` → ``"1 h 2 min 5 s"``;
    None → ``"–"``."""
    if seconds is None:
        return "–"
    s = int(round(seconds))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    parts = ([f"{h} h"] if h else []) + ([f"{m} min"] if h or m else []) + [f"{s} s"]
    return " ".join(parts)


def format_machine(machine: Mapping[str, Any]) -> str:
    """``"Intel Xeon …, 2 cores, 23.4 GiB memory, Linux-…"``."""
    cores = machine.get("cores")
    usable = machine.get("usable_cores")
    cores_text = f"{cores} cores" + ("" if usable in (None, cores) else f", {usable} usable")
    memory = machine.get("memory_gib")
    return (f"{machine.get('cpu') or 'unknown CPU'}, {cores_text}, "
            f"{'?' if memory is None else memory} GiB memory, "
            f"{machine.get('os') or 'unknown OS'}")


def format_commit(commit: Mapping[str, Any]) -> str:
    """``"abc1234"``, ``"abc1234 with 3 tracked files changed"``, or why there is none."""
    if not commit.get("sha"):
        return f"unknown ({commit.get('note', 'not recorded')})"
    short = commit["sha"][:7]
    if not commit.get("dirty"):
        return f"`{short}`"
    n = commit.get("changed_count", len(commit.get("changed", [])))
    return f"`{short}` with {n} tracked file{'s' if n != 1 else ''} changed"


def format_run(run: Mapping[str, Any]) -> str:
    """The stamp as Markdown list items: commit, machine, dates, wall times and their sources."""
    lines = [f"- commit {format_commit(run.get('commit', {}))}",
             f"- machine: {format_machine(run.get('machine', {}))}"
             + (f"; JAX {run['machine']['jax']}" if run.get("machine", {}).get("jax") else "")]
    if "evaluated_at" in run:
        lines.append(f"- evaluated {run['evaluated_at']}, stamped {run.get('date')}")
    else:
        lines.append(f"- written {run.get('written_at')}, stamped {run.get('date')}")
    wall, notes = run.get("wall_s"), run.get("wall_notes", {})
    if wall:
        for key in ("total", "training", "evaluation"):
            if wall.get(key) is not None:
                lines.append(f"- wall time, {key}: {format_duration(wall[key])}; "
                             f"{notes.get(key, '')}")
    return "\n".join(lines) + "\n"


def render_experiment(record: Mapping[str, Any], path: Path | str) -> str:
    """One experiment's section of ``docs/results.md``."""
    kind = table_kind(record["metrics"], path)
    title = ("Table 3: MPJPE (mm), 21 joints" if kind == "table3"
             else "Table 2: MPJPE (mm) per action; the paper's rows as printed")
    frames = record.get("frames") or {}
    counted = frames.get("frames") or {}
    scored = ""
    if counted:
        scored = (f"{counted.get('scored')} of {counted.get('total')} test frames scored "
                  f"({counted.get('seen')} of seen subjects {frames.get('seen_subjects')}, "
                  f"{counted.get('unseen')} unseen)")
        if frames.get("cameras"):
            scored += "; the vision stream saw cameras " + ", ".join(map(str, frames["cameras"]))
        scored += ".\n\n"
    return "\n".join([
        f"## {record['experiment']}\n",
        f"From `{record['run'].get('results')}` (record `{path}`):\n",
        format_run(record["run"]),
        scored + f"### {title}\n",
        format_metrics(record["metrics"], path),
        MEAN_NOTES[kind] + "\n",
        "### The claims\n",
        format_claims(record["claims"]),
    ])


def _image(height_width: Any) -> str:
    """``[1080, 1920]`` (height, width, as the benchmarks write it) → ``"1920×1080"``."""
    if isinstance(height_width, list | tuple) and len(height_width) == 2:
        return f"{height_width[1]}×{height_width[0]}"
    return str(height_width)


def _bench_rows(bench: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(benchmark, headline) of each section of ``bench.json`` that ``make bench`` writes, as
    far as its keys are there."""
    rows: list[tuple[str, str]] = []
    pvh = bench.get("pvh") or {}
    if "jax_ms_per_frame" in pvh:
        rows.append(("PVH volume (`benchmarks.pvh_bench`)",
                     f"{pvh['jax_ms_per_frame']} ms a frame (jit, median wall; "
                     f"{pvh.get('views')} views at {_image(pvh.get('image'))}) against "
                     f"{pvh.get('numpy_ms_per_frame')} ms for the NumPy oracle: "
                     f"{pvh.get('speedup')}×"))
    convnet = bench.get("convnet") or {}
    if "jax_samples_per_s" in convnet:
        peer = (f" against PyTorch's {convnet['torch_samples_per_s']} (ratio {convnet['ratio']})"
                if "torch_samples_per_s" in convnet else
                f" (PyTorch peer: {convnet.get('torch_note', 'not run')})")
        rows.append(("ConvNet train step (`benchmarks.convnet_bench`)",
                     f"{convnet['jax_samples_per_s']} volumes/s, {convnet.get('jax_ms_per_step')}"
                     f" ms a step of {convnet.get('batch')}{peer}"))
    dataset = bench.get("dataset") or {}
    if "frames_per_s" in dataset:
        rows.append(("Dataset build (`benchmarks.dataset_bench`)",
                     f"{dataset['frames_per_s']} frame sets/s at {_image(dataset.get('image'))}, "
                     f"{dataset.get('workers')} workers ({dataset.get('frame_sets')} frame sets "
                     f"in {dataset.get('seconds')} s)"))
    scaling = bench.get("dataset_scaling") or {}
    for row in scaling.get("rows") or []:
        ratio = row.get("vs_pool_1")
        rows.append((f"Build scaling, {row.get('build')} (`benchmarks.dataset_scaling`)",
                     f"{row.get('frames_per_s')} frame sets/s, {row.get('seconds')} s"
                     + ("" if ratio is None else f", {ratio}× pool 1")))
    hd = bench.get("dataset_1080p") or {}
    for key, rate in (hd.get("frame_sets_per_s") or {}).items():
        ratio = (hd.get("ratio_to_decode") or {}).get(key)
        rows.append((f"1920×1080 build, {key} (`benchmarks.dataset_1080p`)",
                     f"{rate} frame sets/s" + ("" if ratio is None
                                              else f", {ratio}× the decode floor's time")))
    return rows


def render_bench(record: Mapping[str, Any], path: Path | str) -> str:
    """The benchmarks' section of ``docs/results.md``: the stamp and one row per headline."""
    bench = record["bench"]
    rows = _bench_rows(bench)
    known = {"pvh", "convnet", "dataset", "dataset_scaling", "dataset_1080p"}
    others = sorted(set(bench) - known)
    return "\n".join([
        "## Benchmarks (`make bench`)\n",
        f"From `{record['run'].get('results')}` (record `{path}`; every section lists its own "
        "settings there):\n",
        format_run(record["run"]),
        "| benchmark | headline |\n| --- | --- |\n"
        + "".join(f"| {name} | {text} |\n" for name, text in rows),
        *([f"Also in the file: {', '.join(others)}.\n"] if others else []),
    ])


def load_records(records_dir: Path = RECORDS_DIR) -> dict[str, dict[str, Any]]:
    """``{record path: record}`` of every ``*.json`` under ``records_dir``, sorted by path;
    FileNotFoundError naming the folder when it holds none, ValueError naming a file that is
    not a record."""
    records_dir = Path(records_dir)
    paths = sorted(records_dir.rglob("*.json")) if records_dir.is_dir() else []
    if not paths:
        raise FileNotFoundError(f"{records_dir}: no records (*.json); record a run first "
                                f"({COMMAND}, after make eval or make demo)")
    out = {}
    for path in paths:
        record = _read_json(path, "a record")
        if not isinstance(record, dict) or record.get("kind") not in ("evaluation", "bench"):
            raise ValueError(f"{path}: not a record of {COMMAND} (no kind evaluation or bench)")
        out[str(path)] = record
    return out


def render_results(records: Mapping[str, Mapping[str, Any]]) -> str:
    """``docs/results.md`` from ``{record path: record}``: the header, each experiment in path
    order, then the benchmarks."""
    header = (
        f"<!-- Generated by `{COMMAND}` (python -m tcjax.evaluation.results_doc render) from "
        "docs/results/*.json. Do not edit it: rerun the experiment and the command. -->\n"
        "# Results\n\n"
        f"Written by `{COMMAND}` from the records in `docs/results/`, one per experiment: the "
        "last run of it that was evaluated and stamped (`results/<experiment>/metrics.json`, "
        "`claims.json` and `run.json`, copied there). Earlier runs are in git's history of "
        "those records (`git log -p docs/results/`). Every number below is read from them, "
        "none typed.\n")
    experiments = [render_experiment(r, p) for p, r in records.items()
                   if r["kind"] == "evaluation"]
    benches = [render_bench(r, p) for p, r in records.items() if r["kind"] == "bench"]
    return "\n".join([header, *experiments, *benches])


def readme_block(record: Mapping[str, Any], path: Path | str) -> str:
    """The README's demo block (between the markers): ``README_ROWS`` of its Table 3, and the
    run's wall time, commit, date and machine. ValueError naming ``path`` when the record has
    none of those rows."""
    present = [s for s in README_ROWS if s in record["metrics"]]
    if not present:
        raise ValueError(f"{path}: none of the README's rows {README_ROWS} in its metrics")
    run = record["run"]
    total = (run.get("wall_s") or {}).get("total")
    what = (run.get("wall_notes") or {}).get("total", "")
    took = (f"took **{format_duration(total)}** ({what})" if total is not None
            else "was not timed as a whole")
    date = (run.get("evaluated_at") or "")[:10]
    return (
        f"<!-- written by {COMMAND} from {Path(path).as_posix()}; edits here are overwritten "
        "-->\n"
        "Table 3 of the demo, 21 joints, MPJPE (mm); *mean*: over every test frame, each "
        "weighing the same.\n\n"
        + format_metrics(record["metrics"], path, present)
        + f"\nThe run behind this table {took}, at commit "
        f"{format_commit(run.get('commit', {}))} on {date}, on "
        f"{format_machine(run.get('machine', {}))}. Every row, the claims and the stamp: "
        "[docs/results.md](docs/results.md).\n")


def fill_block(text: str, block: str, path: Path | str,
               begin: str = README_BEGIN, end: str = README_END) -> str:
    """``text`` with what lies between the lines ``begin`` and ``end`` replaced by ``block``,
    every other byte as it was. ValueError naming ``path`` unless each marker occurs once,
    ``begin`` first."""
    counts = {m: text.count(m) for m in (begin, end)}
    if counts != {begin: 1, end: 1}:
        raise ValueError(f"{path}: expected one {begin} and one {end} line, found "
                         f"{counts[begin]} and {counts[end]}")
    head, rest = text.split(begin, 1)
    if end not in rest:
        raise ValueError(f"{path}: {end} comes before {begin}")
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{block.rstrip()}\n{end}{tail}"


def render(records_dir: Path = RECORDS_DIR, out: Path = RESULTS_MD, readme: Path = README,
           demo: str = DEMO_RECORD) -> tuple[Path, Path]:
    """Writes ``out`` from every record in ``records_dir`` and fills ``readme``'s block from the
    ``demo`` record; returns both paths. Writes nothing unless both could be made."""
    records = load_records(records_dir)
    demo_path = Path(records_dir) / f"{demo}.json"
    if str(demo_path) not in records or records[str(demo_path)]["kind"] != "evaluation":
        raise FileNotFoundError(f"{demo_path}: no record of the {demo} experiment, whose table "
                                f"the README shows: make demo, then {COMMAND}")
    readme = Path(readme)
    if not readme.is_file():
        raise FileNotFoundError(f"{readme}: not found (the README whose block is filled)")
    # newline="" keeps the README's line endings byte for byte.
    with open(readme, encoding="utf-8", newline="") as f:
        filled = fill_block(f.read(), readme_block(records[str(demo_path)], demo_path), readme)
    text = render_results(records)
    return files.write_text(out, text), files.write_text(readme, filled)


# --- the command line ----------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tcjax.evaluation.results_doc",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("stamp", help="write <results>/run.json (or <bench>.run.json)")
    which = s.add_mutually_exclusive_group(required=True)
    which.add_argument("--results", type=Path, help="an evaluation's folder (tcjax.evaluate --out)")
    which.add_argument("--bench", type=Path, help="make bench's results/bench.json")
    s.add_argument("--workdir", type=Path, help="the training's workdir, for its wall time")
    s.add_argument("--wall_s", type=float, help="total wall seconds, as the caller measured")
    s.add_argument("--wall_of", help="what --wall_s covers, e.g. 'make demo, install included'")
    s.add_argument("--evaluation_started", type=float,
                   help="when the evaluation began, seconds since the epoch (date +%%s)")
    r = sub.add_parser("record", help="copy stamped evaluations into docs/results/<name>.json")
    which = r.add_mutually_exclusive_group(required=True)
    which.add_argument("--results", type=Path, help="one evaluation's folder")
    which.add_argument("--all", action="store_true",
                       help="every stamped folder under --results_root, and its bench.json")
    r.add_argument("--name", help="the record's name (default: the folder's path under "
                                  "--results_root)")
    r.add_argument("--results_root", type=Path, default=RESULTS_ROOT)
    r.add_argument("--records", type=Path, default=RECORDS_DIR)
    d = sub.add_parser("render", help="write docs/results.md and the README's demo block")
    d.add_argument("--records", type=Path, default=RECORDS_DIR)
    d.add_argument("--out", type=Path, default=RESULTS_MD)
    d.add_argument("--readme", type=Path, default=README)
    d.add_argument("--demo", default=DEMO_RECORD, help="the record the README's block shows")
    return p


def _record_all(args: argparse.Namespace) -> list[Path]:
    folders, unstamped = stamped_results(args.results_root)
    for line in unstamped:
        print(f"results_doc: left out {line}", file=sys.stderr)
    written = [write_record(experiment_record(f, experiment_name(f, args.results_root)),
                            args.records) for f in folders]
    bench = args.results_root / "bench.json"
    if bench.is_file():
        if bench_stamp_path(bench).is_file():
            written.append(write_record(bench_record(bench), args.records))
        else:
            print(f"results_doc: left out {bench}: no {bench_stamp_path(bench)}",
                  file=sys.stderr)
    if not written:
        raise FileNotFoundError(f"{args.results_root}: no stamped evaluation to record")
    return written


def run(argv: Sequence[str]) -> int:
    """The command line (``argv`` without the program name); returns the exit code: 1 with one
    line naming the problem, 2 for bad arguments (argparse)."""
    args = _parser().parse_args(list(argv))
    try:
        if args.command == "stamp":
            if args.bench is not None:
                path = files.write_json(bench_stamp_path(args.bench), bench_stamp(args.bench))
            else:
                path = files.write_json(args.results / STAMP_NAME, stamp(
                    args.results, args.workdir, args.wall_s, args.wall_of,
                    args.evaluation_started))
            written = [path]
        elif args.command == "record":
            if args.all:
                written = _record_all(args)
            else:
                name = args.name or experiment_name(args.results, args.results_root)
                written = [write_record(experiment_record(args.results, name), args.records)]
        else:
            written = list(render(args.records, args.out, args.readme, args.demo))
    except (FileNotFoundError, ValueError) as e:
        print(f"results_doc {args.command}: error: {e}", file=sys.stderr)
        return 1
    for path in written:
        print(f"results_doc {args.command}: wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
