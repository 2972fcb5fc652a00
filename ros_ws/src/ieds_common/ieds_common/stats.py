"""Run statistics kept in O(1) per sample (ROS-free)."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class RingStats:
    """Count, mean, max and percentiles of a whole run, O(1) per sample.

    A histogram of ``n_bins`` bins of ``bin_width`` (default 5 µs in ns, up to 100 ms; larger
    values count in the last bin, and ``max`` is exact): percentiles are bin centres, so a
    1 Hz report inside a 1 kHz loop costs nothing and covers every sample since the start.
    """

    def __init__(self, bin_width: float = 5_000.0, n_bins: int = 20_000) -> None:
        self.bin = float(bin_width)
        # a list, not an array: a list item counts up in a tenth of a numpy element's time
        # (the 1 kHz loops add some samples every period)
        self.hist = [0] * int(n_bins)
        self._last = int(n_bins) - 1
        self.n = 0
        self.max = 0.0
        self.sum = 0.0
        self.top = 0          # highest bin used: percentiles scan only up to it

    def add(self, x: float) -> None:
        """Count one sample."""
        i = int(x / self.bin)
        last = self._last
        i = 0 if i < 0 else last if i > last else i
        self.hist[i] += 1
        if i > self.top:
            self.top = i
        self.n += 1
        self.sum += x
        if x > self.max:
            self.max = x

    def percentiles(self, qs: Sequence[float]) -> list[float]:
        """Several percentiles (bin centres; the overflow bin reports ``max``)."""
        if not self.n:
            return [float("nan")] * len(qs)
        cum = np.cumsum(self.hist[:self.top + 1])
        out = []
        for q in qs:
            i = int(np.searchsorted(cum, q / 100.0 * self.n, side="left"))
            i = min(i, self._last)
            out.append(self.max if i == self._last else min((i + 0.5) * self.bin,
                                                                    self.max))
        return out

    def percentile(self, q: float) -> float:
        """One percentile (see :meth:`percentiles`)."""
        return self.percentiles((q,))[0]

    @property
    def mean(self) -> float:
        """Mean of the samples (NaN before the first)."""
        return self.sum / self.n if self.n else float("nan")
