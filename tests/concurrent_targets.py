"""Module-level targets for the worker processes of tests/test_concurrent_runs.py (a worker is
sent its function by reference, so it must be importable and import little)."""

from __future__ import annotations

import json
import os
from pathlib import Path


def record(payload: tuple[str, str, list[str]]) -> None:
    """``payload`` = (directory, run, runs it waits for): raises RuntimeError if one of those has
    not finished, or if the run is named ``boom``; else writes ``<run>.done`` with this
    process's id and cores."""
    directory, name, after = Path(payload[0]), payload[1], payload[2]
    early = [n for n in after if not (directory / f"{n}.done").exists()]
    if early:
        raise RuntimeError(f"{name} started before {early} finished")
    if name == "boom":
        raise RuntimeError("boom went off")
    (directory / f"{name}.done").write_text(json.dumps(
        {"pid": os.getpid(), "cores": sorted(os.sched_getaffinity(0))}))
