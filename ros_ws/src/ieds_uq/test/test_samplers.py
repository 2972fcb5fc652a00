"""Sample tables: seeded, stratified, Saltelli layout, distributions onto physical values."""
from __future__ import annotations

import numpy as np
from scipy import stats

from ieds_uq.samplers import sample_table, unit_samples
from ieds_uq.spec import spec_from_dict


def make(method="mc", n=64, seed=1, params=None):
    params = params or {"drivetrain.k_a": {"dist": "uniform", "low": 0.9, "high": 1.1,
                                           "relative": True},
                        "drivetrain.c_a": {"dist": "normal", "mean": 12.0, "sd": 0.0}}
    return spec_from_dict({"outputs": ["modes"], "parameters": params,
                           "sampler": {"method": method, "samples": n, "seed": seed}})


def test_seeded_and_reproducible():
    for m in ("mc", "lhs", "saltelli"):
        a, b = sample_table(make(m)), sample_table(make(m))
        assert np.array_equal(a.values, b.values) and np.array_equal(a.seeds, b.seeds)
        assert not np.array_equal(a.values, sample_table(make(m, seed=2)).values)


def test_lhs_has_one_point_per_stratum():
    n = 50
    u = unit_samples("lhs", n, 3, 7)
    for j in range(3):
        assert sorted(np.floor(u[:, j] * n).astype(int)) == list(range(n))


def test_saltelli_rows():
    assert unit_samples("saltelli", 8, 5, 1).shape == (8 * (5 + 2), 5)
    assert unit_samples("saltelli", 8, 5, 1, second_order=True).shape == (8 * (2 * 5 + 2), 5)


def test_relative_uniform_and_zero_sd():
    from ieds_plant.params import load_params

    k_a = load_params("paper", warn=False).drivetrain.k_a
    t = sample_table(make("mc", n=200))
    ka = t.values[:, 0]
    assert ka.min() >= 0.9 * k_a and ka.max() <= 1.1 * k_a
    assert np.all(t.values[:, 1] == 12.0)            # sd 0: exactly the mean


def test_distributions_follow_their_cdf():
    params = {"drivetrain.k_a": {"dist": "lognormal", "median": 8000.0, "sigma": 0.2},
              "drivetrain.c_a": {"dist": "truncnormal", "mean": 12.0, "sd": 3.0, "low": 10.0,
                                 "high": 20.0}}
    t = sample_table(make("lhs", n=400, params=params))
    ln = stats.lognorm(s=0.2, scale=8000.0)
    tn = stats.truncnorm((10 - 12) / 3, (20 - 12) / 3, loc=12, scale=3)
    assert stats.kstest(t.values[:, 0], ln.cdf).pvalue > 0.01
    assert stats.kstest(t.values[:, 1], tn.cdf).pvalue > 0.01
    assert t.values[:, 1].min() >= 10.0 and t.values[:, 1].max() <= 20.0
