"""Progress of long stages (generating shards, embedding frames): a bar on a terminal, lines in a log.

tqdm draws one bar and redraws it with carriage returns, which is right on a terminal and wrong
everywhere else: in a log file or a pipe the redraws become one endless line, and tqdm's default
of switching itself off there (``disable=None``) leaves a long stage silent. `progress_bar` keeps
tqdm's counts, rates and ETA in both places: on a terminal it is tqdm as usual; elsewhere it writes
a complete line every `LINE_INTERVAL_S` seconds (and one at the end), which a study echoes to its
console (`embodied_aux.study.cli`) while the log keeps them all.
"""
from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import Any, TextIO

__all__ = ["LINE_INTERVAL_S", "progress_bar", "shown_path"]

#: Seconds between two progress lines when the output is not a terminal.
LINE_INTERVAL_S = 10.0


_ESCAPES = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


class _Lines:
    """A file for tqdm that turns each redraw into one line (no carriage returns, no bar glyphs)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream, self.last = stream, ""

    def write(self, text: str) -> int:
        line = _ESCAPES.sub("", text.replace("\r", "")).strip()  # cursor moves of a bar below another one
        if line and line != self.last:  # tqdm's close redraws the last state once more
            self.stream.write(line + "\n")
            self.last = line
        return len(text)

    def flush(self) -> None:
        self.stream.flush()


def progress_bar(*, enabled: bool = True, file: TextIO | None = None, interval_s: float | None = None, **kwargs: Any) -> Any:
    """A `tqdm.tqdm` over ``kwargs`` (``total``, ``unit``, ``desc``, ``initial``...) that reports on
    a terminal as a bar and elsewhere as a line every ``interval_s`` seconds (`LINE_INTERVAL_S`).
    ``enabled=False``: silent."""
    from tqdm import tqdm

    stream = sys.stderr if file is None else file
    if not enabled:
        return tqdm(disable=True, **kwargs)
    isatty = getattr(stream, "isatty", None)
    if isatty is not None and isatty():
        return tqdm(file=stream, dynamic_ncols=True, **kwargs)
    every = LINE_INTERVAL_S if interval_s is None else interval_s
    # no bar: "make-data: 12/40 shards 30% [01:20<03:05, 0.15 shards/s]"; maxinterval: a line even when updates are rare
    kwargs.setdefault("position", 0)  # lines, not a screen: never placed below another bar
    return tqdm(file=_Lines(stream), mininterval=every, maxinterval=max(every, 1.0), ascii=True, ncols=0, **kwargs)


def shown_path(path: Path | str, cwd: Path | None = None) -> str:
    """``path`` as the console shows it: relative to ``cwd`` (default: the current directory) when it
    lies under it, so a line reads as the user typed the folder; otherwise as given."""
    full, base = Path(os.path.abspath(path)), Path(os.path.abspath(Path.cwd() if cwd is None else cwd))
    try:
        return str(full.relative_to(base))
    except ValueError:
        return str(path)
