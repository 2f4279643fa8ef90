"""A tqdm progress bar over simulated seconds, episodes or any monotone quantity."""

from __future__ import annotations

import sys
import time
from typing import TextIO

from tqdm import tqdm

# Redraw at most this often (s): smooth on a terminal, few lines in a log file.
TTY_REFRESH_S = 0.2
LOG_REFRESH_S = 10.0


def expected_end_s(t: float, c: float, plan_duration: float) -> float:
    """When a run that ends with its task should end: the time so far plus what is left
    of the plan at nominal speed. Exact at the end (c = plan_duration), and it grows
    while the shield slows the task, so a bar over simulated time ends at the real
    duration rather than the nominal one."""
    return t + max(plan_duration - c, 0.0)


class Progress:
    """A bar that is moved *to* a value, not *by* an increment.

    Args:
        total: the value at which the bar is full (``update_to`` may move it).
        desc: the label.
        enabled: False draws nothing.
        unit: unit of ``total``.
        decimals: decimals of the count (0 for whole episodes).
        file: where to draw (default: stderr).
    """

    def __init__(self, total: float, desc: str, *, enabled: bool = True, unit: str = "s",
                 decimals: int = 1, file: TextIO | None = None) -> None:
        stream = file if file is not None else sys.stderr
        self._interval = TTY_REFRESH_S if stream.isatty() else LOG_REFRESH_S
        self._total = float(total)
        self._noted = -float("inf")
        self._bar = tqdm(
            total=round(self._total, 2), desc=desc, unit=unit, disable=not enabled,
            mininterval=self._interval, file=stream,
            bar_format=f"{{desc}}: {{percentage:3.0f}}%|{{bar}}| {{n:.{decimals}f}}/"
            f"{{total:.{decimals}f}} {{unit}} [{{elapsed}}<{{remaining}}{{postfix}}]",
        )

    def update_to(self, value: float, total: float | None = None) -> None:
        """Move the bar to ``value``, after setting a new ``total`` if one is given."""
        if total is not None and total != self._total:
            self._total = float(total)
            self._bar.total = round(self._total, 2)
        target = min(max(float(value), 0.0), self._total)
        if target > self._bar.n:
            self._bar.update(target - self._bar.n)

    def note(self, text: str) -> None:
        """Show ``text`` after the bar (at most once per refresh interval)."""
        now = time.monotonic()
        if now - self._noted >= self._interval:
            self._noted = now
            self._bar.set_postfix_str(text)

    def close(self) -> None:
        self._bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
