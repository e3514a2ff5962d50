"""The dataset build on Apache Beam (data_pipelines.total_capture.beam_build) gives what the process
pool gives, and a Beam build that fails or is killed leaves no dataset that reads as complete.

The examples are compared decoded, key by key and in file order, as bytes with their dtypes and
shapes: the serialised records themselves differ between any two builds made in different
processes, pool or Beam (the protobuf map of an example's features is written in an order that
varies from process to process; the messages are equal). The metadata files are compared byte for
byte.

The builds here are of dummy_data's mattes config, on the DirectRunner with two worker
processes: the two that take 20-30 s on 2 cores (Beam against the pool, and ``kill -9``) are
marked heavy (``make test-heavy``), the failing one runs in ``make test``. ``-m beam_full`` adds
the pvh config through both command lines.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

beam = pytest.importorskip("apache_beam", reason="the Beam path needs the beam extra")

import tensorflow_datasets as tfds  # noqa: E402
from apache_beam.options.pipeline_options import PipelineOptions  # noqa: E402

from data_pipelines.total_capture import beam_build, pool, sequence  # noqa: E402
from data_pipelines.total_capture.total_capture_dataset_builder import Builder  # noqa: E402
from tcjax.util import files  # noqa: E402
from tests.conftest import DUMMY  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DUMMY_SPLITS = {"train": 5, "test": 10, "test_seen": 5, "test_unseen": 5}
TWO_PROCESSES = "runner=DirectRunner,direct_num_workers=2,direct_running_mode=multi_processing"
IN_PROCESS = "runner=DirectRunner,direct_num_workers=1,direct_running_mode=in_memory"


def _options(flags: str) -> PipelineOptions:
    return PipelineOptions(flags=[f"--{f}" for f in flags.split(",")])


def _prepare(data_dir: Path, config: str, beam_flags: str | None, num_workers: int = 1) -> Builder:
    builder = Builder(
        data_dir=str(data_dir), config=config, file_format="array_record", num_workers=num_workers
    )
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(
            manual_dir=str(DUMMY),
            compute_stats=tfds.download.ComputeStatsMode.SKIP,
            beam_options=None if beam_flags is None else _options(beam_flags),
        )
    )
    return builder


def _version_dir(data_dir: Path, config: str) -> Path:
    return data_dir / "total_capture" / config / str(Builder.VERSION)


def _decoded(data_dir: Path, config: str) -> dict[str, list[tuple[str, dict[str, tuple]]]]:
    """split → its examples in file order: (sequence/frame, feature → (dtype, shape, bytes))."""
    out = {}
    sources = tfds.data_source(f"total_capture/{config}", data_dir=str(data_dir))
    for split, source in sources.items():
        rows = []
        for example in source:
            arrays = {k: np.asarray(v) for k, v in example.items()}
            key = f"{arrays['sequence'].item().decode()}/{int(arrays['frame'])}"
            rows.append((key, {k: (a.dtype.str, a.shape, a.tobytes()) for k, a in arrays.items()}))
        out[split] = rows
    return out


def _assert_same_builds(a: Path, b: Path, config: str, by_tfds_cli: bool = False) -> None:
    """The two builds' examples are equal decoded, in the same order, and their metadata files
    (metadata, features, dataset_info: splits, shard lengths and sizes) byte for byte; but for
    ``by_tfds_cli`` (``b`` built by ``tfds build <directory>``, which imports the builder as
    ``total_capture.total_capture_dataset_builder``), dataset_info's ``moduleName``."""
    decoded_a, decoded_b = _decoded(a, config), _decoded(b, config)
    assert {s: len(rows) for s, rows in decoded_a.items()} == DUMMY_SPLITS
    for split in DUMMY_SPLITS:
        keys_a = [key for key, _ in decoded_a[split]]
        assert keys_a == [key for key, _ in decoded_b[split]], split
        for (key, features_a), (_, features_b) in zip(
            decoded_a[split], decoded_b[split], strict=True
        ):
            assert features_a == features_b, f"{split} {key}"
    for name in ("metadata.json", "features.json", "dataset_info.json"):
        text_a = (_version_dir(a, config) / name).read_bytes()
        text_b = (_version_dir(b, config) / name).read_bytes()
        if by_tfds_cli and name == "dataset_info.json":
            info_a, info_b = json.loads(text_a), json.loads(text_b)
            assert info_b.pop("moduleName") == "total_capture.total_capture_dataset_builder"
            module = info_a.pop("moduleName")
            assert module == "data_pipelines.total_capture.total_capture_dataset_builder"
            assert info_a == info_b, name
        else:
            assert text_a == text_b, name


@pytest.mark.heavy
def test_beam_and_pool_builds_give_the_same_examples_and_metadata(tmp_path):
    pool_builder = _prepare(tmp_path / "pool", "mattes", None)
    beam_builder = _prepare(tmp_path / "beam", "mattes", TWO_PROCESSES)
    _assert_same_builds(tmp_path / "pool", tmp_path / "beam", "mattes")
    reports = dict(beam_builder.info.metadata["sequences"])
    assert sorted(reports) == ["s1/rom1", "s1/walking2", "s4/acting3"]
    assert reports == json.loads(json.dumps(dict(pool_builder.info.metadata["sequences"])))
    for report in reports.values():  # what the metadata carries per sequence
        assert {"stream_frames", "dropped_frames", "skeleton", "mattes"} <= set(report)
    # Only the dataset is left: no reports directory, no scratch space, nothing incomplete.
    config_dir = _version_dir(tmp_path / "beam", "mattes").parent
    assert [p.name for p in config_dir.iterdir()] == [str(Builder.VERSION)]
    assert not any(p.is_dir() for p in _version_dir(tmp_path / "beam", "mattes").iterdir())


def test_a_sequence_that_fails_on_beam_is_named_and_leaves_no_dataset(tmp_path, monkeypatch):
    real = sequence.build_sequence

    def failing(entry, *args, **kwargs):
        if entry.sequence == "walking2":
            raise OSError(28, "No space left on device")  # as a full disk mid-sequence
        return real(entry, *args, **kwargs)

    monkeypatch.setattr(sequence, "build_sequence", failing)
    with pytest.raises(pool.SequenceBuildError, match=r"s1/walking2: OSError: .*No space left"):
        _prepare(tmp_path / "tfds", "mattes", IN_PROCESS)
    config_dir = _version_dir(tmp_path / "tfds", "mattes").parent
    assert not _version_dir(tmp_path / "tfds", "mattes").exists()
    assert all(p.name.startswith("incomplete.") for p in config_dir.iterdir())
    with pytest.raises(Exception):  # noqa: B017 (tfds raises its own kinds: nothing to read)
        tfds.data_source("total_capture/mattes", data_dir=str(tmp_path / "tfds"))


_BEAM_BUILD = r"""
import sys
import tensorflow_datasets as tfds
from apache_beam.options.pipeline_options import PipelineOptions
from data_pipelines.total_capture.total_capture_dataset_builder import Builder

Builder(data_dir=sys.argv[2], config="mattes", file_format="array_record").download_and_prepare(
    download_config=tfds.download.DownloadConfig(
        manual_dir=sys.argv[1],
        beam_options=PipelineOptions(flags=[f"--{f}" for f in sys.argv[3].split(",")])))
"""


@pytest.mark.heavy
def test_a_beam_build_killed_outright_leaves_no_dataset_and_its_workers_exit(tmp_path):
    """``kill -9`` of the launcher while the Beam workers build: no version directory (tfds
    renames its incomplete directory into place only after the pipeline and the metadata), the
    next build clears what was left, and the worker processes do not outlive the launcher."""
    psutil = pytest.importorskip("psutil")
    data_dir = tmp_path / "tfds"
    config_dir = _version_dir(data_dir, "mattes").parent
    launcher = subprocess.Popen(
        [sys.executable, "-c", _BEAM_BUILD, str(DUMMY), str(data_dir), TWO_PROCESSES],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )  # fmt: skip
    workers: list = []
    try:
        deadline = time.monotonic() + 240
        while not list(config_dir.glob("incomplete.*/reports/*.json")):  # a sequence is built
            assert launcher.poll() is None, launcher.stderr.read().decode()[-3000:]
            assert time.monotonic() < deadline, "no sequence was built within 240 s"
            time.sleep(0.2)
        workers = psutil.Process(launcher.pid).children(recursive=True)
        assert workers, "the DirectRunner should build in worker processes"
        launcher.send_signal(signal.SIGKILL)
        assert launcher.wait(timeout=30) == -signal.SIGKILL
        _, alive = psutil.wait_procs(workers, timeout=60)
        assert not alive, f"Beam workers outlived the killed launcher: {alive}"
    finally:
        if launcher.poll() is None:
            launcher.kill()
        for p in workers:
            if p.is_running():
                p.kill()
        launcher.stderr.close()
    assert not _version_dir(data_dir, "mattes").exists()
    leftovers = list(config_dir.iterdir())
    assert leftovers and all(p.name.startswith("incomplete.") for p in leftovers)
    with pytest.raises(Exception):  # noqa: B017 (tfds raises its own kinds: nothing to read)
        tfds.data_source("total_capture/mattes", data_dir=str(data_dir))

    builder = _prepare(data_dir, "mattes", IN_PROCESS)  # the next build clears up and finishes
    assert [p.name for p in config_dir.iterdir()] == [str(Builder.VERSION)]
    assert {k: v.num_examples for k, v in builder.info.splits.items()} == DUMMY_SPLITS


def test_reports_missing_after_the_pipeline_are_named(tmp_path):
    files.write_json(beam_build.report_path(tmp_path, "s1/rom1"), {"num_frames": 5})
    assert beam_build.read_reports(tmp_path, ["s1/rom1"]) == {"s1/rom1": {"num_frames": 5}}
    with pytest.raises(RuntimeError, match=r"without the reports of \['s4/acting3'\]"):
        beam_build.read_reports(tmp_path, ["s1/rom1", "s4/acting3"])


@pytest.mark.beam_full
def test_both_command_lines_build_on_beam_what_the_pool_builds(tmp_path):
    """The pvh config through ``python -m data_pipelines.total_capture --beam_pipeline_options``
    and through ``tfds build``, each equal to the pool's build with two workers."""
    pytest.importorskip("mlcroissant", reason="tfds build imports it: the beam extra")
    _prepare(tmp_path / "pool", "pvh", None, num_workers=2)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    commands = {
        "cli": [sys.executable, "-m", "data_pipelines.total_capture", "--config=pvh",
                f"--manual_dir={DUMMY}", f"--data_dir={tmp_path / 'cli'}",
                f"--beam_pipeline_options={TWO_PROCESSES}"],
        "tfds": [str(Path(sys.executable).with_name("tfds")), "build",
                 str(REPO / "data_pipelines" / "total_capture"), "--config=pvh",
                 "--file_format=array_record",
                 f"--manual_dir={DUMMY}", f"--data_dir={tmp_path / 'tfds'}",
                 f"--beam_pipeline_options={TWO_PROCESSES}"],
    }  # fmt: skip
    for name, command in commands.items():
        run = subprocess.run(command, capture_output=True, text=True, cwd=REPO, env=env,
                             timeout=600)  # fmt: skip
        assert run.returncode == 0, f"{name}: {run.stderr[-3000:]}"
        _assert_same_builds(tmp_path / "pool", tmp_path / name, "pvh", by_tfds_cli=name == "tfds")
