"""Training on two JAX processes (one CPU device each, coordinator on localhost) against one
process with two forced CPU devices: the same parameters, metrics and outputs (rtol 1e-5), and
after ``kill -9`` of one process, a relaunch that finishes as the uninterrupted run.

Both runs are marked heavy (``make test-heavy``): one trains the fusion layer through
tcjax.training.trainer.fit (about a minute on 2 cores), the other the whole pipeline. Every
process is a subprocess running tests/multiprocess_run.py. The pieces below, without processes,
run in ``make test``.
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

from tcjax import launch
from tcjax.data import input as tcinput
from tcjax.training import distributed, stages
from tests import multiprocess_run
from tests.helpers import array_values, restore_state, stage_tasks, step_lines, tiny_config

REPO = Path(__file__).resolve().parents[1]
RTOL, ATOL = 1e-5, 1e-7
HEARTBEAT_S = 5     # the coordination service's heartbeat timeout in these runs
EXIT_AFTER_KILL_S = 90  # how long the survivor may take to stop after its partner is killed
RUN_TIMEOUT_S = 900


def _env(devices: int) -> dict[str, str]:
    """The subprocesses' environment: CPU, ``devices`` devices, this checkout's tcjax."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(JAX_PLATFORMS="cpu", PYTHONPATH=str(REPO))
    if devices > 1:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    return env


def _start(workdir: Path, layout: Path, *, devices: int = 1, place: tuple[int, int] | None = None,
           port: int | None = None, linger: str | None = None) -> subprocess.Popen:
    """One tests.multiprocess_run process; ``place`` = (process id, count); its output goes to
    ``<workdir>.<id>.log``."""
    command = [sys.executable, "-m", "tests.multiprocess_run", str(workdir), str(layout),
               f"--heartbeat_timeout_s={HEARTBEAT_S}"]
    if place is not None:
        command += [f"--coordinator_address=localhost:{port}", f"--num_processes={place[1]}",
                    f"--process_id={place[0]}"]
    if linger is not None:
        command.append(f"--linger_after={linger}")
    log_path = Path(f"{workdir}.{0 if place is None else place[0]}.log")
    with log_path.open("a") as log:  # the child holds its own copy of the descriptor
        proc = subprocess.Popen(command, cwd=REPO, env=_env(devices), stdout=log,
                                stderr=subprocess.STDOUT)
    proc.log_path = log_path
    return proc


def _tail(proc: subprocess.Popen, chars: int = 3000) -> str:
    """The end of a process's output (its log file)."""
    return proc.log_path.read_text(errors="replace")[-chars:]


def _finish(procs: list[subprocess.Popen], timeout_s: float = RUN_TIMEOUT_S) -> None:
    """Waits for every process; fails with the log of the first that did not succeed."""
    deadline = time.monotonic() + timeout_s
    try:
        for p in procs:
            p.wait(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    for p in procs:
        assert p.returncode == 0, f"exit {p.returncode}:\n{_tail(p)}"


def two_devices(workdir: Path, layout: Path) -> None:
    """The reference: one process, two forced CPU devices."""
    _finish([_start(workdir, layout, devices=2)])


def two_processes(workdir: Path, layout: Path, linger: str | None = None
                  ) -> list[subprocess.Popen]:
    """Two processes with one CPU device each, started (not waited for)."""
    port = launch.free_port()
    return [_start(workdir, layout, place=(i, 2), port=port, linger=linger) for i in range(2)]


def kill_one_after_checkpoint(procs: list[subprocess.Popen], workdir: Path, victim: int
                              ) -> float:
    """Waits until both processes linger after their checkpoint, kills ``victim`` with SIGKILL,
    and returns the seconds the other then took to exit (it must exit, not hang)."""
    markers = [workdir / f".lingering.process{i}" for i in range(2)]
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while not all(m.exists() for m in markers):
        for p in procs:
            assert p.poll() is None, f"exited early ({p.returncode}):\n{_tail(p)}"
        assert time.monotonic() < deadline, "no process reached the checkpoint"
        time.sleep(0.2)
    os.kill(procs[victim].pid, signal.SIGKILL)
    killed = time.monotonic()
    survivor = procs[1 - victim]
    try:
        survivor.wait(timeout=EXIT_AFTER_KILL_S)
    except subprocess.TimeoutExpired:
        survivor.kill()
        pytest.fail(f"process {1 - victim} still runs {EXIT_AFTER_KILL_S} s after process "
                    f"{victim} was killed:\n{_tail(survivor)}")
    procs[victim].wait()
    assert procs[victim].returncode == -signal.SIGKILL
    # JAX's coordination service ended it (LOG(FATAL): SIGABRT) because its partner died.
    assert survivor.returncode == -signal.SIGABRT, _tail(survivor)
    assert "the JAX distributed service detected fatal errors" in _tail(survivor, 100_000)
    for m in markers:
        m.unlink()
    return time.monotonic() - killed


def _close(a, b, what: str) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype, what
    if a.dtype.kind in "biu" or a.dtype.kind in "SU":
        np.testing.assert_array_equal(a, b, err_msg=what)
    else:
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=what)


def assert_same_run(expected: Path, got: Path, tasks: dict[str, object]) -> None:
    """``got`` trained what ``expected`` did: per run (``tasks``: run name → its task) the same
    logged metrics and checkpoints, and for a pipeline the same summary, estimates and
    predictions."""
    for run, task in tasks.items():
        want, have = step_lines(expected / run), step_lines(got / run)
        assert [x["step"] for x in have] == [x["step"] for x in want], run
        for a, b in zip(want, have, strict=True):
            assert a.keys() == b.keys(), run
            for key in a:
                _close(a[key], b[key], f"{run} step {a['step']} {key}")
        for step in sorted({int(p.name) for p in (expected / run / "checkpoints").iterdir()
                            if p.name.isdigit()}):
            a, b = restore_state(expected / run, task, step), restore_state(got / run, task, step)
            for x, y in zip(_leaves(a), _leaves(b), strict=True):
                _close(x, y, f"{run} checkpoint {step}")
        for path in sorted((expected / run / "estimates").glob("*.npy")):
            np.testing.assert_allclose(np.load(got / run / "estimates" / path.name),
                                       np.load(path), rtol=RTOL, atol=ATOL, err_msg=str(path))
    if (expected / "summary.json").exists():
        want, have = (json.loads((d / "summary.json").read_text()) for d in (expected, got))
        assert want["stages"].keys() == have["stages"].keys()
        for run, result in want["stages"].items():
            assert have["stages"][run]["best_step"] == result["best_step"], run
            _close(have["stages"][run]["val_mpjpe_mm"], result["val_mpjpe_mm"], run)
        for path in sorted((expected / "predictions").glob("*.npz")):
            a, b = np.load(path), np.load(got / "predictions" / path.name)
            assert a.files == b.files
            for key in a.files:
                _close(a[key], b[key], f"{path.name} {key}")


def _leaves(state) -> list[np.ndarray]:
    import jax

    return [array_values(x) for x in jax.tree.leaves(state)]


def _layout(path: Path, layout: dict) -> Path:
    path.write_text(json.dumps(layout))
    return path


FUSION = {"what": "fusion", "train": {"batch_size": 4, "eval_batch_size": 4, "num_steps": 4,
                                      "eval_every_steps": 2, "log_every_steps": 1}}


@pytest.mark.heavy
def test_two_processes_train_as_two_devices_and_resume_after_kill_9(tmp_path):
    # The fusion layer, 4 steps of a global batch of 4 (2 rows per process), validated and
    # checkpointed at steps 0 (its initial state: validate_at_start), 2 and 4. Both processes
    # linger after the step-2 checkpoint; one is killed; the relaunched pair resumes at step 2
    # and must end where the reference ends.
    layout = _layout(tmp_path / "layout.json", FUSION)
    two_devices(tmp_path / "two_devices", layout)
    procs = two_processes(tmp_path / "two_processes", layout, linger="fusion:2")
    survivor_s = kill_one_after_checkpoint(procs, tmp_path / "two_processes", victim=1)
    print(f"process 0 exited {survivor_s:.1f} s after process 1 was killed")
    lines = step_lines(tmp_path / "two_processes" / "fusion")
    assert [x["step"] for x in lines] == [0, 1, 2, 2]  # killed after step 2's checkpoint
    _finish(two_processes(tmp_path / "two_processes", layout))
    task = stages.fusion_task(tiny_config().fusion, 21)
    assert_same_run(tmp_path / "two_devices", tmp_path / "two_processes", {"fusion": task})
    # Process 0 alone wrote the metrics; process 1 kept no nonfinite batch or log of its own.
    assert sorted(p.name for p in (tmp_path / "two_processes" / "fusion").iterdir()
                  if p.is_file()) == ["metrics.jsonl"]


PIPELINE = {"what": "pipeline", "stages": ["pvh", "lstm", "fusion"], "folds": 2,
            "train": {"pvh": {"batch_size": 4, "eval_batch_size": 4, "num_steps": 4,
                              "eval_every_steps": 2}}}


@pytest.mark.heavy
def test_the_pipeline_on_two_processes_trains_as_on_two_devices_and_resumes(tmp_path):
    # Every stage, cross-fitted over two folds (ten runs), then the predictions: once without
    # interruption, once with the coordinator's process (0) killed after the ConvNet's
    # step-2 checkpoint (its fold runs done) and the pair relaunched.
    layout = _layout(tmp_path / "layout.json", PIPELINE)
    two_devices(tmp_path / "two_devices", layout)
    summary = json.loads((tmp_path / "two_devices" / "summary.json").read_text())
    config = multiprocess_run.pipeline_config(PIPELINE)
    by_stage = stage_tasks(config)
    tasks = {run: by_stage[run.split("/")[0]] for run in summary["stages"]}
    assert len(tasks) == 10
    _finish(two_processes(tmp_path / "uninterrupted", layout))
    assert_same_run(tmp_path / "two_devices", tmp_path / "uninterrupted", tasks)
    for run in tasks:  # one writer: one event file per run
        assert len(list((tmp_path / "uninterrupted" / run / "tensorboard").iterdir())) == 1, run
    procs = two_processes(tmp_path / "killed", layout, linger="pvh:2")
    survivor_s = kill_one_after_checkpoint(procs, tmp_path / "killed", victim=0)
    print(f"process 1 exited {survivor_s:.1f} s after process 0 was killed")
    assert not (tmp_path / "killed" / "lstm_pvh").exists()
    _finish(two_processes(tmp_path / "killed", layout))
    assert_same_run(tmp_path / "two_devices", tmp_path / "killed", tasks)


# --- the pieces, without processes ------------------------------------------------------------


class _Sharding:
    """A stand-in for a NamedSharding: which rows of a batch this process's devices hold."""

    def __init__(self, *spans):
        self.spans = spans

    def addressable_devices_indices_map(self, shape):
        return {k: (slice(a, b),) for k, (a, b) in enumerate(self.spans)}


def test_local_rows_are_the_block_of_this_process_devices():
    assert distributed.local_rows(_Sharding((4, 6), (6, 8)), 8) == (4, 8)
    assert distributed.local_rows(_Sharding((0, 8)), 8) == (0, 8)
    with pytest.raises(ValueError, match=r"hold the rows \[\(0, 2\), \(4, 6\)\] of a batch"):
        distributed.local_rows(_Sharding((0, 2), (4, 6)), 8)


def test_each_process_reads_its_rows_of_the_one_process_batches():
    source = list(range(10))
    whole = tcinput.training_batches(source, (), batch_size=4, seed=3, start=2)
    parts = [tcinput.training_batches(source, (), batch_size=4, seed=3, start=2, rows=rows)
             for rows in ((0, 2), (2, 4))]
    for _ in range(4):  # across an epoch's end
        np.testing.assert_array_equal(np.concatenate([next(p) for p in parts]), next(whole))
    with pytest.raises(ValueError, match=r"rows: expected one of the equal blocks of a batch "
                       r"of 4, got \(1, 3\)"):
        tcinput.training_batches(source, (), batch_size=4, seed=3, rows=(1, 3))


def test_an_ordered_pass_is_padded_and_split_by_rows():
    # 5 records in batches of 4: the second batch is 4, then the last record three times.
    np.testing.assert_array_equal(tcinput.batch_rows(5, 4, (0, 4)), [0, 1, 2, 3, 4, 4, 4, 4])
    np.testing.assert_array_equal(tcinput.batch_rows(5, 4, (2, 4)), [2, 3, 4, 4])


@pytest.mark.parametrize("args, message", [
    (("off", "localhost:1", None, None), "--distributed=off contradicts --coordinator_address"),
    (("auto", None, 2, 2), "--process_id=2 must be below --num_processes=2"),
    (("auto", None, 0, None), "--num_processes: expected a positive integer, got 0"),
    (("auto", "localhost", 2, 0), "--coordinator_address: expected host:port"),
    (("auto", None, 2, 1), "given without --coordinator_address"),
    (("sometimes", None, None, None), "--distributed: expected one of"),
])
def test_inconsistent_launcher_flags_are_refused_naming_the_flag(args, message):
    with pytest.raises(ValueError, match=message):
        distributed.wanted(*args, environ={})


def test_the_launcher_says_when_to_start():
    assert not distributed.wanted("auto", None, None, None, environ={})
    assert distributed.wanted("auto", "localhost:1234", 2, 0, environ={})
    assert distributed.wanted("auto", None, None, None,
                              environ={"JAX_COORDINATOR_ADDRESS": "h:1"})
    assert distributed.wanted("auto", None, None, None, environ={"SLURM_STEP_NUM_TASKS": "4"})
    # A batch script outside srun: the allocation's 4 tasks, but this is one process.
    assert not distributed.wanted("auto", None, None, None, environ={"SLURM_NTASKS": "4"})
    assert distributed.wanted("on", None, None, None, environ={})
    assert not distributed.wanted("off", None, None, None,
                                  environ={"JAX_COORDINATOR_ADDRESS": "h:1"})


def test_the_local_launcher_gives_each_process_its_place():
    commands = launch.process_commands(2, 1234, ["--config=c.py", "--workdir=w"])
    assert [c[-3:] for c in commands] == [
        ["--coordinator_address=localhost:1234", "--num_processes=2", f"--process_id={i}"]
        for i in range(2)]
    with pytest.raises(ValueError, match="--process_id: the launcher sets it"):
        launch.process_commands(2, 1234, ["--process_id=1"])


def test_a_batch_the_devices_cannot_split_names_the_config_key(monkeypatch):
    from tcjax.training import pipeline

    config = tiny_config()
    config.lstm.train.eval_batch_size = 3
    monkeypatch.setattr(pipeline.jax, "device_count", lambda: 2)
    with pytest.raises(ValueError, match=r"lstm.train.eval_batch_size: expected a multiple of "
                       r"the 2 devices of the 1 processes, got 3"):
        pipeline.check_config(config)
