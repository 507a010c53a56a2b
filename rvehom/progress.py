"""One progress line on stderr, redrawn in place at most every MIN_INTERVAL seconds (the explicit
path's bar and the static path's line; rank 0 only: the callers pass enabled)."""

from __future__ import annotations

import sys
import time


class ProgressLine:
    """A line redrawn with a carriage return; close() ends it if one was drawn."""

    MIN_INTERVAL = 0.5          # s between redraws (a forced redraw ignores it)

    def __init__(self, enabled: bool = True, stream=None):
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.t0, self.last, self.drawn = time.perf_counter(), None, False

    def due(self, force: bool = False) -> float | None:
        """The time now if a redraw is due (enabled, and the first, forced or MIN_INTERVAL after the
        last), else None."""
        if not self.enabled:
            return None
        now = time.perf_counter()
        if not force and self.last is not None and now - self.last < self.MIN_INTERVAL:
            return None
        self.last = now
        return now

    def draw(self, text: str) -> None:
        """Replace the line by text."""
        self.drawn = True
        self.stream.write("\r" + text)
        self.stream.flush()

    def close(self) -> None:
        """End the line (if one was drawn)."""
        if self.enabled and self.drawn:
            self.stream.write("\n")
            self.stream.flush()
