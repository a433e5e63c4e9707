"""One status line on a terminal, redrawn in place (carriage return, erase to the end of the
line) at most every ``every_s`` seconds, and erased before anything else is written to the
same terminal. ``pidrone echo -n`` and ``pidrone log export`` say how far they are with it."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TextIO

ERASE = "\r\x1b[K"


class ProgressLine:
    def __init__(
        self, out: TextIO, every_s: float = 0.25, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.out = out
        self.every_s = every_s
        self.clock = clock
        self.shown = False
        self.drawn_at = -math.inf

    def due(self, now: float) -> bool:
        """Whether ``every_s`` has passed since the line was last drawn."""
        return now - self.drawn_at >= self.every_s

    def draw(self, text: str, now: float) -> None:
        self.drawn_at = now
        self.out.write(ERASE + text)
        self.out.flush()
        self.shown = True

    def erase(self) -> None:
        if self.shown:
            self.out.write(ERASE)
            self.out.flush()
            self.shown = False
