"""`embodied_aux.progress`: complete lines with counts and an ETA where the output is not a terminal."""
from __future__ import annotations

import io

from embodied_aux.progress import progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_outside_a_terminal_each_report_is_one_line_with_counts_and_eta() -> None:
    out = io.StringIO()
    bar = progress_bar(total=4, unit="shard", desc="make-data", file=out, interval_s=0.0)
    for _ in range(4):
        bar.update(1)
    bar.close()
    text = out.getvalue()
    assert "\r" not in text and text.endswith("\n")
    lines = text.splitlines()
    assert lines[-1].startswith("make-data: 100% 4/4 [") and "shard/s" in lines[-1]
    assert any("2/4" in line and "<" in line for line in lines)  # elapsed<remaining: the ETA
    assert len(lines) == len(set(lines))  # close does not repeat the last report


def test_on_a_terminal_it_is_a_redrawn_bar_and_disabled_it_is_silent() -> None:
    tty = _Terminal()
    bar = progress_bar(total=2, desc="embed", file=tty)
    bar.update(2)
    bar.close()
    assert "\r" in tty.getvalue()
    quiet = io.StringIO()
    bar = progress_bar(total=2, desc="embed", file=quiet, enabled=False)
    bar.update(2)
    bar.close()
    assert quiet.getvalue() == ""


def test_a_line_beside_another_open_bar_carries_no_cursor_moves() -> None:
    other = progress_bar(total=3, desc="outer", file=io.StringIO(), interval_s=0.0)
    out = io.StringIO()
    bar = progress_bar(total=2, desc="inner", file=out, interval_s=0.0)
    bar.update(2)
    bar.close()
    other.close()
    assert "\x1b" not in out.getvalue() and out.getvalue().splitlines()[-1].startswith("inner: 100% 2/2")
