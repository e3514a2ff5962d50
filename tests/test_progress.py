"""tcjax.util.progress: a bar in a log file redraws rarely; on a terminal as tqdm does."""

from __future__ import annotations

import io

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


def test_a_terminal_keeps_tqdm_s_interval_unless_told():
    assert progress.bar_options(_Terminal())["mininterval"] == 0.1
    assert progress.bar_options(_Terminal(), terminal_interval_s=1.0)["mininterval"] == 1.0
    assert progress.bar_options(io.StringIO())["mininterval"] == progress.LOG_INTERVAL_S
    assert not progress.is_terminal(None) and not progress.is_terminal(object())
