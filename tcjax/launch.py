"""Several tcjax.main processes on this machine, one CPU device each: multi-controller JAX tried
out locally (``make train-multiprocess NPROC=2``).

    python -m tcjax.launch --nproc=2 -- --config=experiments/demo.py:runlocal --workdir=work/mp

Starts ``--nproc`` processes of ``python -m tcjax.main <the flags after -->``, each told the
coordinator (``localhost`` and a free port, or ``--port``), the number of processes and its
number. Output is theirs (process 0 logs; the others only warn). When one process fails, the
others are given ``--grace_s`` seconds to stop by themselves (the coordination service stops
them once it misses the dead one's heartbeats) and are then killed; the exit code is the
first failure's. On a cluster the launcher is the scheduler's (docs/scale.md, "Training on many JAX
processes").
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Sequence

from absl import app, flags

_NPROC = flags.DEFINE_integer("nproc", 2, "How many processes to start.", lower_bound=1)
_PORT = flags.DEFINE_integer("port", None, "The coordinator's port; default a free one.")
_GRACE = flags.DEFINE_float("grace_s", 60.0, "Seconds the others get to stop after a failure.")


def free_port() -> int:
    """A TCP port on localhost that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def process_commands(nproc: int, port: int, args: Sequence[str]) -> list[list[str]]:
    """One ``python -m tcjax.main`` command line per process: ``args`` and its place."""
    for flag in ("--coordinator_address", "--num_processes", "--process_id", "--distributed"):
        if any(a == flag or a.startswith(f"{flag}=") for a in args):
            raise ValueError(f"{flag}: the launcher sets it; drop it from the flags after --")
    return [[sys.executable, "-m", "tcjax.main", *args, f"--coordinator_address=localhost:{port}",
             f"--num_processes={nproc}", f"--process_id={i}"] for i in range(nproc)]


def run(commands: Sequence[Sequence[str]], grace_s: float) -> int:
    """Runs ``commands`` side by side (on CPU: ``JAX_PLATFORMS=cpu`` unless set); returns 0
    when all succeed, else the first failure's exit code, once every process has ended."""
    env = dict(os.environ)
    env.setdefault("JAX_PLATFORMS", "cpu")
    procs = [subprocess.Popen(list(c), env=env) for c in commands]
    failed, deadline = None, None
    try:
        while any(p.poll() is None for p in procs):
            for p in procs:
                if failed is None and p.returncode not in (None, 0):
                    failed, deadline = p.returncode, time.monotonic() + grace_s
            if deadline is not None and time.monotonic() > deadline:
                for p in procs:
                    if p.poll() is None:
                        p.kill()
            time.sleep(0.2)
    finally:
        for p in procs:  # Ctrl-C, or a failure of the launcher itself: leave nothing behind
            if p.poll() is None:
                p.kill()
            p.wait()
    if failed is None:
        failed = next((p.returncode for p in procs if p.returncode != 0), 0)
    return failed if failed >= 0 else 128 - failed  # killed by signal N: the shell's 128 + N


def main(argv: Sequence[str]) -> int:
    args = list(argv[1:])
    if args[:1] == ["--"]:
        args = args[1:]
    try:
        commands = process_commands(_NPROC.value, _PORT.value or free_port(), args)
    except ValueError as e:
        raise app.UsageError(str(e)) from e
    return run(commands, _GRACE.value)


if __name__ == "__main__":
    app.run(main)
