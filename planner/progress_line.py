"""A progress line on the terminal, for the commands that run long (plan, bench, sweep)."""

from __future__ import annotations

import sys


def progress_line(fraction: float, text: str, *, last: bool, width: int = 30) -> None:
    """One line of progress on stderr, redrawn in place: a bar ``fraction`` full, then
    ``text``; ``last`` ends the line."""
    n = int(width * min(max(fraction, 0.0), 1.0))
    end = "\n" if last else ""
    sys.stderr.write(f"\r[{'#' * n}{'-' * (width - n)}] {text}   {end}")
    sys.stderr.flush()
