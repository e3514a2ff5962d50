"""tcjax.evaluation.results_doc: stamps that say where and when a run was made, records copied
from an evaluation's files, and docs/results.md and the README's block rendered from them with
the numbers of metrics.json and claims.json."""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tcjax.evaluation import results_doc, tables
from tcjax.evaluation.tables import STREAM_NAMES

# Values whose one-decimal rounding differs from their truncation, a null (no frames) and an
# integer, as metrics.json may hold them.
METRICS = {
    "pvh": dict(zip(tables.COLUMNS, [59.04, 133.66, 93.75, 94.0, None, 66.349, 93.71],
                    strict=True)),
    "pvh_tsp": dict(zip(tables.COLUMNS, [75.4, 131.9, 99.0, 90.7, None, 88.0, 102.0],
                        strict=True)),
    "imu": dict(zip(tables.COLUMNS, [28.51, 46.3, 37.3, 26.4, None, 23.9, 34.449], strict=True)),
    "fused": dict(zip(tables.COLUMNS, [34.9, 58.8, 49.5, 39.4, None, 42.0, 48], strict=True)),
    "mean_pose": dict(zip(tables.COLUMNS, [149.9, 171.5, 158.9, 138.4, None, 152.4, 157.96],
                          strict=True)),
}
CLAIMS = {
    "on": "unseen subjects, 21 joints, MPJPE (mm), frames of extra_metrics.json",
    "frames": 360, "takes": 6, "confidence": 0.95, "resamples": 2000, "seed": 0,
    "interval": "95 % t-interval over takes", "bootstrap_interval": "95 % percentile bootstrap",
    "claims": [
        {"claim": "PVH-TSP beats PVH", "stream": "pvh_tsp", "baseline": "pvh",
         "stream_mm": 101.83, "baseline_mm": 91.04, "margin_mm": -10.79, "holds": False,
         "interval_mm": [-26.81, 8.94], "verdict": "not resolved", "takes": 6,
         "bootstrap_interval_mm": [-20.02, 1.5], "bootstrap_verdict": "not resolved",
         "resamples": 2000},
        {"claim": "Fused beats PVH-TSP", "stream": "fused", "baseline": "pvh_tsp",
         "stream_mm": 48.41, "baseline_mm": 101.83, "margin_mm": 53.42, "holds": True,
         "interval_mm": [36.4, 69.2], "verdict": "holds", "takes": 6, "resamples": 2000,
         "bootstrap_interval_mm": [40.0, 66.0], "bootstrap_verdict": "holds"},
        {"claim": "Fused beats Average", "stream": "fused", "baseline": "average",
         "stream_mm": 48.41, "baseline_mm": None, "margin_mm": None, "holds": None,
         "interval_mm": None, "verdict": None, "takes": 6, "resamples": 2000},
    ],
}
RUN = {
    "date": "2026-05-01T12:10:00Z", "evaluated_at": "2026-05-01T12:09:40Z",
    "commit": {"sha": "6ee9697" + "0" * 33, "dirty": False, "changed_count": 0, "changed": []},
    "machine": {"cpu": "Intel(R) Xeon(R) CPU @ 2.20GHz", "cores": 2, "usable_cores": 2,
                "memory_gib": 23.5, "os": "Linux-6.1-x86_64", "jax": "0.7.0"},
    "wall_s": {"total": 532.4, "training": 315.0, "evaluation": 18.2},
    "wall_notes": {"total": "make demo, install included", "training": "file times",
                   "evaluation": "from --evaluation_started"},
    "results": "results/demo", "workdir": "work/demo", "sha256": {},
}
README = ("# tcjax\r\n\r\nIntro — with a non-ASCII dash and CRLF lines.\r\n\r\n"
          f"{results_doc.README_BEGIN}\nold table, to be replaced\n{results_doc.README_END}\n"
          "\nAfter the block: µ, trailing spaces   \n")


def _record(name="demo", metrics=METRICS, claims=CLAIMS, run=RUN):
    return {"kind": "evaluation", "experiment": name, "run": run, "metrics": metrics,
            "claims": claims, "frames": {"frames": {"scored": 720, "total": 720, "seen": 360,
                                                    "unseen": 360, "left_out": {}},
                                         "seen_subjects": [1, 2, 3], "cameras": None}}


def _tree(tmp_path, records=None, readme=README):
    """A records folder holding ``records`` ({name: record}, default the demo's) and a README;
    returns (records dir, results.md path, README path)."""
    records_dir = tmp_path / "docs" / "results"
    for name, record in (records or {"demo": _record()}).items():
        path = records_dir / f"{name}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record))
    readme_path = tmp_path / "README.md"
    readme_path.write_bytes(readme.encode("utf-8"))
    return records_dir, tmp_path / "docs" / "results.md", readme_path


def _table_rows(markdown: str) -> dict[str, list[str]]:
    """``{display name: cells}`` of the first Markdown table with an ``MPJPE (mm)`` header."""
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| MPJPE (mm) |"))
    rows = {}
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    return rows


def _shown(v):
    return "–" if v is None else f"{v:.1f}"


# --- render --------------------------------------------------------------------------------------


def test_results_md_shows_every_value_of_metrics_json_as_rounded():
    text = results_doc.render_results({"docs/results/demo.json": _record()})
    rows = _table_rows(text)
    assert list(rows) == [STREAM_NAMES[s] for s in METRICS]
    for stream, row in METRICS.items():
        assert rows[STREAM_NAMES[stream]] == [_shown(row[c]) for c in tables.COLUMNS], stream
    # Spelled out, so that a rounding of the renderer's own cannot agree with itself.
    assert rows["PVH"] == ["59.0", "133.7", "93.8", "94.0", "–", "66.3", "93.7"]
    assert rows["Fused"][-1] == "48.0" and rows["Mean pose"][-1] == "158.0"


def test_results_md_has_the_header_the_stamp_the_mean_and_the_claims():
    text = results_doc.render_results({"docs/results/demo.json": _record()})
    assert text.startswith("<!-- Generated by `make results-doc`")
    assert "Do not edit" in text.splitlines()[0]
    assert "## demo" in text
    assert "commit `6ee9697`" in text
    assert "Intel(R) Xeon(R) CPU @ 2.20GHz, 2 cores, 23.5 GiB memory, Linux-6.1" in text
    assert "evaluated 2026-05-01T12:09:40Z" in text
    assert "wall time, total: 8 min 52 s; make demo, install included" in text
    assert "wall time, training: 5 min 15 s" in text
    assert "wall time, evaluation: 18 s" in text
    assert "720 of 720 test frames scored (360 of seen subjects [1, 2, 3], 360 unseen)" in text
    assert "each frame weighing the same" in text  # tables.paper_table's mean
    assert ("| PVH-TSP beats PVH | 101.8 vs 91.0 | -10.8 | [-26.8, 8.9] | not resolved "
            "| [-20.0, 1.5] | not resolved |") in text
    assert ("| Fused beats PVH-TSP | 48.4 vs 101.8 | 53.4 | [36.4, 69.2] | holds "
            "| [40.0, 66.0] | holds |") in text
    assert "| Fused beats Average | 48.4 vs – | – | – | n/a | – | n/a |" in text
    assert "Verdict interval: 95 % t-interval over takes." in text
    assert "Beside it: 95 % percentile bootstrap, 2000 resamples, seed 0." in text


def test_a_dirty_tree_and_a_missing_time_are_said():
    run = RUN | {"commit": {"sha": "a" * 40, "dirty": True, "changed_count": 3,
                            "changed": ["x", "y", "z"]},
                 "wall_s": {"total": None, "training": None, "evaluation": 18.2}}
    text = results_doc.render_results({"docs/results/demo.json": _record(run=run)})
    assert "commit `aaaaaaa` with 3 tracked files changed" in text
    assert "wall time, total" not in text and "wall time, training" not in text
    block = results_doc.readme_block(_record(run=run), "docs/results/demo.json")
    assert "was not timed as a whole" in block


def test_render_fills_the_readme_block_and_leaves_every_other_byte(tmp_path):
    records_dir, out, readme = _tree(tmp_path)
    results_doc.render(records_dir, out, readme)
    after = readme.read_bytes().decode("utf-8")
    head, rest = README.split(results_doc.README_BEGIN)
    _, tail = rest.split(results_doc.README_END)
    assert after.startswith(head + results_doc.README_BEGIN + "\n")
    assert after.endswith(results_doc.README_END + tail)
    inside = after[len(head) + len(results_doc.README_BEGIN):-len(results_doc.README_END + tail)]
    assert "old table" not in inside
    rows = _table_rows(inside)
    assert list(rows) == ["PVH", "IMU", "Fused", "Mean pose"]
    for stream in results_doc.README_ROWS:
        assert rows[STREAM_NAMES[stream]] == [_shown(METRICS[stream][c]) for c in tables.COLUMNS]
    assert "took **8 min 52 s** (make demo, install included)" in inside
    assert "commit `6ee9697` on 2026-05-01" in inside
    # A second render changes nothing: the block is replaced, not appended to.
    results_doc.render(records_dir, out, readme)
    assert readme.read_bytes().decode("utf-8") == after
    assert out.read_text().startswith("<!-- Generated by")


def test_the_readme_block_shows_only_the_rows_the_demo_has(tmp_path):
    metrics = {s: METRICS[s] for s in ("pvh", "pvh_tsp", "mean_pose")}
    block = results_doc.readme_block(_record(metrics=metrics), "demo.json")
    assert list(_table_rows(block)) == ["PVH", "Mean pose"]
    with pytest.raises(ValueError, match="demo.json: none of the README's rows"):
        results_doc.readme_block(_record(metrics={"pvh_tsp": METRICS["pvh_tsp"]}), "demo.json")


@pytest.mark.parametrize("readme", [
    "# no markers\n",
    f"only the start\n{results_doc.README_BEGIN}\n",
    f"{results_doc.README_END}\nreversed\n{results_doc.README_BEGIN}\n",
    f"{results_doc.README_BEGIN}\n{results_doc.README_END}\n{results_doc.README_BEGIN}\n",
])
def test_render_refuses_a_readme_without_its_markers_and_writes_nothing(tmp_path, readme):
    records_dir, out, readme_path = _tree(tmp_path, readme=readme)
    with pytest.raises(ValueError, match=str(readme_path)):
        results_doc.render(records_dir, out, readme_path)
    assert readme_path.read_text() == readme
    assert not out.exists()


def test_render_refuses_a_missing_demo_record_naming_it(tmp_path):
    records_dir, out, readme = _tree(tmp_path, {"other": _record("other")})
    with pytest.raises(FileNotFoundError, match=str(records_dir / "demo.json")):
        results_doc.render(records_dir, out, readme)
    assert not out.exists() and readme.read_bytes() == README.encode("utf-8")


def test_render_refuses_an_empty_records_folder_and_a_foreign_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no records"):
        results_doc.render(tmp_path / "none", tmp_path / "r.md", tmp_path / "README.md")
    records_dir, out, readme = _tree(tmp_path, {"demo": _record(), "stray": {"a": 1}})
    with pytest.raises(ValueError, match="stray.json: not a record"):
        results_doc.render(records_dir, out, readme)


def test_table2_records_show_its_headers_the_paper_and_its_mean():
    from tcjax.evaluation import table2

    values = [100.0 + i + 0.04 for i in range(len(table2.COLUMNS))]
    metrics = {"pvh": dict(zip(table2.COLUMNS, values, strict=True))}
    claims = {"on": "the test subjects (S9, S11), 17 joints, MPJPE (mm)", "frames": 10,
              "takes": 1, "confidence": 0.95, "resamples": 20, "seed": 0, "claims": [
                  {"claim": "PVH beats Mean pose", "stream": "pvh", "baseline": "mean_pose",
                   "stream_mm": 1.0, "baseline_mm": 2.0, "margin_mm": 1.0, "holds": True,
                   "interval_mm": None, "verdict": "not resolved", "takes": 1}]}
    text = results_doc.render_experiment(_record("h36m_demo", metrics, claims), "h.json")
    assert "| MPJPE (mm) | " + " | ".join(table2.HEADERS) + " |" in text
    rows = _table_rows(text)
    assert rows["PVH"] == [f"{v:.1f}" for v in values]
    assert "PVH-TSP (paper)" in rows
    assert "each action weighing the same" in text
    assert "| 1.0 | none: 1 take | not resolved |" in text


def test_unknown_columns_are_refused_naming_the_record():
    with pytest.raises(ValueError, match="bad.json: metrics columns"):
        results_doc.render_experiment(_record(metrics={"pvh": {"mean": 1.0}}), "bad.json")


def test_bench_headlines():
    bench = {
        "pvh": {"jax_ms_per_frame": 12.5, "numpy_ms_per_frame": 900.0, "speedup": 72.0,
                "views": 8, "image": [1080, 1920]},
        "convnet": {"jax_samples_per_s": 101.2, "jax_ms_per_step": 79.1, "batch": 8,
                    "torch_samples_per_s": 90.0, "ratio": 1.124},
        "dataset_scaling": {"rows": [{"build": "pool 2", "seconds": 30.0, "frames_per_s": 5.3,
                                      "vs_pool_1": 1.8}]},
        "later": {"x": 1},
    }
    run = {"date": "2026-05-01T12:00:00Z", "written_at": "2026-05-01T11:00:00Z",
           "commit": RUN["commit"], "machine": RUN["machine"], "results": "results/bench.json"}
    text = results_doc.render_bench({"kind": "bench", "run": run, "bench": bench},
                                    "docs/results/bench.json")
    assert "12.5 ms a frame (jit, median wall; 8 views at 1920×1080)" in text
    assert "900.0 ms for the NumPy oracle: 72.0×" in text
    assert "101.2 volumes/s, 79.1 ms a step of 8 against PyTorch's 90.0 (ratio 1.124)" in text
    assert "| Build scaling, pool 2 (`benchmarks.dataset_scaling`) | 5.3 frame sets/s, 30.0 s, " \
           "1.8× pool 1 |" in text
    assert "Also in the file: later." in text
    assert "written 2026-05-01T11:00:00Z" in text


@pytest.mark.parametrize(("seconds", "text"), [
    (18.2, "18 s"), (532.4, "8 min 52 s"), (3725, "1 h 2 min 5 s"), (3600, "1 h 0 min 0 s"),
    (None, "–"),
])
def test_durations(seconds, text):
    assert results_doc.format_duration(seconds) == text


# --- stamp and record ----------------------------------------------------------------------------


def _git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t",
                           *args], check=True, capture_output=True, text=True).stdout.strip()


def _evaluation(folder: Path, metrics=METRICS, claims=CLAIMS) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "claims.json").write_text(json.dumps(claims))
    (folder / "metrics.json").write_text(json.dumps(metrics))
    return folder


def test_stamp_records_commit_machine_date_and_wall_times(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "tracked.txt").write_text("a\n")
    _git(repo, "add", "tracked.txt")
    _git(repo, "commit", "-q", "-m", "first")
    head = _git(repo, "rev-parse", "HEAD")
    results = _evaluation(tmp_path / "results" / "demo")
    workdir = tmp_path / "work"
    (workdir / "predictions" / "pvh_cams2468").mkdir(parents=True)
    for name, t in (("fingerprint.json", 1000.0), ("predictions/test.npz", 1300.0),
                    ("predictions/pvh_cams2468/test.npz", 1315.5)):
        (workdir / name).write_bytes(b"")
        os.utime(workdir / name, (t, t))
    evaluated = time.time() - 30
    os.utime(results / "metrics.json", (evaluated, evaluated))
    before = dt.datetime.now(dt.UTC).replace(microsecond=0)
    run = results_doc.stamp(results, workdir, wall_s=532.44, wall_of="make demo",
                            evaluation_started=evaluated - 18.0, repo=repo)
    assert run["commit"] == {"sha": head, "dirty": False, "changed_count": 0, "changed": []}
    assert run["machine"]["cores"] == os.cpu_count()
    assert run["machine"]["cpu"] and run["machine"]["os"] and run["machine"]["memory_gib"] > 0
    date = dt.datetime.strptime(run["date"], "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=dt.UTC)
    assert before <= date <= dt.datetime.now(dt.UTC)
    assert run["evaluated_at"] == results_doc._utc(evaluated)
    assert run["wall_s"] == {"total": 532.4, "training": 315.5, "evaluation": 18.0}
    assert run["wall_notes"]["total"] == "make demo"
    assert set(run["sha256"]) == {"metrics.json", "claims.json"}
    # A tracked file changed makes the tree dirty; the stamp names it.
    (repo / "tracked.txt").write_text("b\n")
    dirty = results_doc.stamp(results, repo=repo)["commit"]
    assert dirty["dirty"] is True and dirty["changed"] == ["tracked.txt"]
    # Without a workdir or a start time those times are null, and the notes say why.
    bare = results_doc.stamp(results, repo=repo)
    assert bare["wall_s"] == {"total": None, "training": None, "evaluation": None}
    assert "--workdir" in bare["wall_notes"]["training"]


def test_stamp_outside_git_says_so_and_refuses_a_missing_evaluation(tmp_path):
    results = _evaluation(tmp_path / "r")
    run = results_doc.stamp(results, repo=tmp_path)
    assert run["commit"]["sha"] is None and "no git commit" in run["commit"]["note"]
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "none" / "metrics.json")):
        results_doc.stamp(tmp_path / "none")
    with pytest.raises(ValueError, match="--wall_s"):
        results_doc.stamp(results, wall_s=-1.0, repo=tmp_path)


def test_record_copies_the_stamped_files_and_refuses_a_stale_stamp(tmp_path):
    results = _evaluation(tmp_path / "results" / "demo")
    (results / "run.json").write_text(json.dumps(results_doc.stamp(results, repo=tmp_path)))
    record = results_doc.experiment_record(results, "demo")
    assert record["metrics"] == METRICS and record["claims"] == CLAIMS
    assert record["run"] == json.loads((results / "run.json").read_text())
    path = results_doc.write_record(record, tmp_path / "records")
    assert path == tmp_path / "records" / "demo.json"
    assert json.loads(path.read_text()) == record
    # The evaluation ran again after the stamp: the stamp no longer speaks for its files.
    (results / "metrics.json").write_text(json.dumps({"pvh": METRICS["pvh"]}))
    with pytest.raises(ValueError, match="run.json stamps another metrics.json"):
        results_doc.experiment_record(results, "demo")
    (results / "run.json").unlink()
    with pytest.raises(FileNotFoundError, match=str(results / "run.json")):
        results_doc.experiment_record(results, "demo")


def test_record_refuses_a_metrics_file_that_is_not_a_table(tmp_path):
    results = _evaluation(tmp_path / "r", metrics={"bogus": {"mean": 1.0}})
    (results / "run.json").write_text(json.dumps(results_doc.stamp(results, repo=tmp_path)))
    with pytest.raises(ValueError, match="metrics.json: unknown stream 'bogus'"):
        results_doc.experiment_record(results, "r")


def test_the_command_records_every_stamped_evaluation_then_renders(tmp_path, monkeypatch,
                                                                   capsys):
    monkeypatch.chdir(tmp_path)
    for folder in ("results/demo", "results/cameras/seen_cameras"):
        _evaluation(Path(folder))
        _evaluation(Path(folder) / "joints16")  # a table of the evaluation, not one of its own
        (Path(folder) / "joints16" / "claims.json").unlink()
        assert results_doc.run(["stamp", f"--results={folder}", "--wall_s=60",
                                "--wall_of=make demo"]) == 0
    _evaluation(Path("results/unstamped"))
    Path("results/bench.json").write_text(json.dumps({"pvh": {"jax_ms_per_frame": 3.0}}))
    assert results_doc.run(["stamp", "--bench=results/bench.json"]) == 0
    Path("README.md").write_text(README)
    assert results_doc.run(["record", "--all"]) == 0
    err = capsys.readouterr().err
    assert "left out results/unstamped: no run.json" in err
    assert sorted(p.relative_to("docs/results").as_posix()
                  for p in Path("docs/results").rglob("*.json")) == [
        "bench.json", "cameras/seen_cameras.json", "demo.json"]
    assert results_doc.run(["render"]) == 0
    text = Path("docs/results.md").read_text()
    assert "## cameras/seen_cameras" in text and "## demo" in text
    assert "## Benchmarks" in text and "3.0 ms a frame" in text
    assert "took **1 min 0 s** (make demo)" in Path("README.md").read_text()
    # A bad argument or a missing file is one line naming it, with a non-zero code.
    assert results_doc.run(["record", "--results=results/none"]) == 1
    assert "results/none/run.json: not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        results_doc.run(["stamp", "--results=results/demo", "--wall_s=soon"])
    assert e.value.code == 2


def test_an_evaluation_of_tcjax_evaluate_renders_its_own_numbers(tmp_path):
    from tcjax import evaluate

    # Two takes of a seen and two of an unseen subject, 4 frames each; every stream off the truth
    # by its own constant (mm along x), the IMU's with noise so that its cells differ.
    rng = np.random.default_rng(0)
    keys = [(s, q) for s in (1, 4) for q in ("walking2", "acting3") for _ in range(4)]
    truth = rng.normal(size=(len(keys), 21, 3)) * 0.3
    arrays = {"subject": np.array([s for s, _ in keys], np.int32),
              "sequence": np.array([q for _, q in keys]),
              "frame": np.tile(np.arange(4, dtype=np.int32), 4), "joints": truth}
    for stream, mm in (("pvh", 50.0), ("pvh_tsp", 30.0), ("imu", 40.0), ("imu_tsp", 45.0),
                       ("average", 35.0), ("fused", 20.0), ("mean_pose", 150.0)):
        noise = rng.normal(size=truth.shape) * 0.01 if stream == "imu" else 0.0
        arrays[stream] = truth + [mm / 1000, 0.0, 0.0] + noise
    workdir = tmp_path / "work"
    (workdir / "predictions").mkdir(parents=True)
    np.savez(workdir / "predictions" / "test.npz", **arrays)
    results = tmp_path / "results" / "demo"
    started = time.time()
    evaluate.evaluate(workdir, results, pictures=False)
    (results / "run.json").write_text(json.dumps(results_doc.stamp(
        results, workdir, evaluation_started=started, repo=tmp_path)))
    records_dir = tmp_path / "docs" / "results"
    results_doc.write_record(results_doc.experiment_record(results, "demo"), records_dir)
    _, out, readme = _tree(tmp_path, {"demo": json.loads((records_dir / "demo.json")
                                                         .read_text())})
    results_doc.render(records_dir, out, readme)
    metrics = json.loads((results / "metrics.json").read_text())
    rows = _table_rows(out.read_text())
    for stream, row in metrics.items():
        assert rows[STREAM_NAMES[stream]] == [_shown(row[c]) for c in tables.COLUMNS], stream
    assert rows["Fused"][-1] == "20.0"  # the fixture's fused stream is off by 20 mm
    assert _table_rows((results / "table.md").read_text()) == rows
    claims = json.loads((results / "claims.json").read_text())
    for c in claims["claims"]:
        assert f"| {c['claim']} | {_shown(c['stream_mm'])} vs {_shown(c['baseline_mm'])} |" \
            in out.read_text()
    assert "fingerprint.json" in json.loads((results / "run.json").read_text())[
        "wall_notes"]["training"]  # the fixture's workdir has none: said, not guessed
