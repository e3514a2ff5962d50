"""tcjax.util.progress: a bar in a log file redraws rarely; on a terminal as tqdm does."""

from __future__ import annotations

import io
import time

from tqdm import tqdm

from tcjax.util import progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_bar_in_a_log_redraws_when_it_opens_and_closes_only():
    log = io.StringIO()
    with tqdm(total=5000, desc="steps", **progress.bar_options(log)) as bar:
        for _ in range(5000):
            bar.set_postfix(loss="0.1", refresh=False)
            bar.update(1)
    text = log.getvalue()
    assert text.count("\r") == 2  # opened and closed: the loop takes far less than 30 s
    assert "5000/5000" in text.rsplit("\r", 1)[1] and text.endswith("\n")


def _redraws(stream, **options) -> int:
    """How often a bar of 4 updates 0.12 s apart (over tqdm's 0.1 s interval) draws itself."""
    with tqdm(total=4, desc="steps", **progress.bar_options(stream, **options)) as bar:
        for _ in range(4):
            time.sleep(0.12)
            bar.update(1)
    return stream.getvalue().count("\r")


def test_a_terminal_bar_redraws_at_each_update_unless_told_or_set_to_log(monkeypatch):
    monkeypatch.delenv(progress.AS_LOG_ENV, raising=False)
    assert _redraws(_Terminal()) == 6  # opened, each of the 4 updates, closed
    assert _redraws(_Terminal(), terminal_interval_s=60.0) == 2
    assert _redraws(io.StringIO()) == 2
    monkeypatch.setenv(progress.AS_LOG_ENV, "1")  # processes sharing one terminal
    assert _redraws(_Terminal()) == 2


def test_only_a_stream_that_says_it_is_a_tty_is_a_terminal():
    class _Closed(_Terminal):
        def isatty(self) -> bool:
            raise ValueError("I/O operation on closed file")

    assert progress.is_terminal(_Terminal())
    assert not progress.is_terminal(io.StringIO()) and not progress.is_terminal(_Closed())
    assert not progress.is_terminal(None) and not progress.is_terminal(object())
