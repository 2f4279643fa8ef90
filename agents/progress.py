"""A tqdm progress bar over simulated seconds (or any monotone quantity)."""

from __future__ import annotations

import sys

from tqdm import tqdm

# Redraw at most this often (s): smooth on a terminal, few lines in a log file.
TTY_REFRESH_S = 0.2
LOG_REFRESH_S = 10.0


class Progress:
    """A bar that is moved *to* a value, not *by* an increment.

    Args:
        total: the value at which the bar is full.
        desc: the label.
        enabled: False draws nothing.
        unit: unit of ``total``.
    """

    def __init__(self, total: float, desc: str, *, enabled: bool = True, unit: str = "s") -> None:
        self._total = float(total)
        self._bar = tqdm(
            total=round(self._total, 2), desc=desc, unit=unit, disable=not enabled,
            mininterval=TTY_REFRESH_S if sys.stderr.isatty() else LOG_REFRESH_S,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} {unit} "
            "[{elapsed}<{remaining}]",
        )

    def update_to(self, value: float) -> None:
        target = min(max(float(value), 0.0), self._total)
        if target > self._bar.n:
            self._bar.update(target - self._bar.n)

    def close(self) -> None:
        self._bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
