"""Loop margins against a textbook loop; batch sizes within their bounds."""
from __future__ import annotations

import math

import numpy as np

from ieds_uq.engine import MAX_TASK_S, TARGET_TASK_S, auto_batch_size
from ieds_uq.evaluate import margins


def test_margins_of_2_over_s_plus_1_cubed():
    w = np.logspace(-2, 2, 4000)           # the grid density evaluate.py uses
    loop = 2.0 / (1j * w + 1.0) ** 3
    m = margins(w, loop)
    wc = math.sqrt(2.0 ** (2.0 / 3.0) - 1.0)          # |L(j wc)| = 1
    pm = 180.0 - 3.0 * math.degrees(math.atan(wc))
    assert math.isclose(m["gain_margin_db"], 20 * math.log10(4.0), rel_tol=1e-4)  # |L|=1/4
    assert math.isclose(m["phase_margin_deg"], pm, rel_tol=1e-4)
    assert math.isclose(m["delay_margin_ms"], 1e3 * math.radians(pm) / wc, rel_tol=1e-4)
    assert math.isclose(m["crossover_hz"], wc / (2 * math.pi), rel_tol=1e-4)


def test_batch_size_bounds():
    for todo, workers, cost in ((10_000, 2, 0.8), (112, 2, 0.8), (5000, 2, 2e-5),
                                (16, 1, 0.15), (1, 8, 10.0)):
        b = auto_batch_size(todo, workers, cost)
        assert b >= 1
        assert b * cost >= min(TARGET_TASK_S, cost) - 1e-12
        assert b * cost <= max(MAX_TASK_S, cost) + 1e-12
