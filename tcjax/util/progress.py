"""Progress bars that suit where they are shown: a terminal, or a log file.

Every tqdm bar in tcjax and its builders takes its refresh settings from :func:`bar_options`. On a
terminal a bar redraws itself in place as tqdm does. In a log (stderr redirected to a
file or a pipe: CI, ``make demo > log 2>&1``) each redraw would be one more carriage-return
record in the file, thousands in a long run; there a bar redraws once every
:data:`LOG_INTERVAL_S` seconds, so that a long step still shows it is alive, and once when it
closes.
"""

from __future__ import annotations

import os
import sys
from typing import Any, TextIO

LOG_INTERVAL_S = 30.0
"""Seconds between a bar's redraws when its stream is not a terminal."""

AS_LOG_ENV = "TCJAX_BARS_AS_LOG"
"""Set (to 1) in the environment, bars redraw as in a log even on a terminal: what processes
that share one terminal do (tcjax.training.concurrent_runs), whose bars would overwrite each
other."""


def is_terminal(stream: TextIO | None) -> bool:
    """Whether ``stream`` is an interactive terminal (False for None, files, pipes, and streams
    without ``isatty``, such as pytest's capture)."""
    try:
        return stream is not None and stream.isatty()
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def bar_options(stream: TextIO | None = None, terminal_interval_s: float = 0.1
                ) -> dict[str, Any]:
    """tqdm keyword arguments for a bar written to ``stream`` (default ``sys.stderr``, tqdm's):
    ``file`` and the least seconds between redraws, ``terminal_interval_s`` on a terminal
    (tqdm's default 0.1) and :data:`LOG_INTERVAL_S` elsewhere, where tqdm's monitor thread is
    held to that interval too (``maxinterval``; its default would redraw a slow bar every
    10 s)."""
    stream = sys.stderr if stream is None else stream
    if is_terminal(stream) and not os.environ.get(AS_LOG_ENV):
        return {"file": stream, "mininterval": terminal_interval_s}
    return {"file": stream, "mininterval": LOG_INTERVAL_S, "maxinterval": LOG_INTERVAL_S}
