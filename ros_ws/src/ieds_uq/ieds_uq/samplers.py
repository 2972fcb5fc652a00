"""Sample tables: Monte Carlo (seeded), Latin hypercube and Saltelli (SALib, for Sobol indices).

Each method draws points in the unit hypercube; :meth:`Distribution.ppf` maps every column onto
its input's distribution. The table depends only on the spec (method, N, seed, distributions)
and the base set's nominal values, never on the cluster, so the same seed gives the same table
whatever runs it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ieds_uq.errors import SpecError
from ieds_uq.spec import SweepSpec


@dataclass(frozen=True)
class SampleTable:
    """The rows of a sweep.

    Attributes:
        keys: uncertain keys (columns of ``values``).
        values: (rows, d) input values in physical units.
        seeds: (rows,) per-sample seeds (for stochastic models; recorded with each row).
        unit: (rows, d) the unit-hypercube points behind ``values``.
    """

    keys: tuple[str, ...]
    values: np.ndarray
    seeds: np.ndarray
    unit: np.ndarray

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def row(self, i: int) -> dict[str, float]:
        """Sample ``i`` as ``{key: value}``."""
        return {k: float(v) for k, v in zip(self.keys, self.values[i])}


def salib_problem(d: int) -> dict:
    """SALib's problem over the unit hypercube with ``d`` inputs."""
    return {"num_vars": d, "names": [f"u{i}" for i in range(d)], "bounds": [[0.0, 1.0]] * d}


def unit_samples(method: str, n: int, d: int, seed: int, *, second_order: bool = False
                 ) -> np.ndarray:
    """Points in [0, 1)^d: ``mc`` and ``lhs`` give n rows, ``saltelli`` n (d + 2) rows
    (n (2 d + 2) with ``second_order``)."""
    if method == "mc":
        return np.random.default_rng(seed).random((n, d))
    if method == "lhs":
        if d == 0:
            return np.empty((n, 0))
        from scipy.stats import qmc

        return qmc.LatinHypercube(d=d, seed=np.random.default_rng(seed)).random(n)
    if method == "saltelli":
        import warnings

        from SALib.sample import sobol

        with warnings.catch_warnings():       # N not a power of 2: balance, not correctness
            warnings.simplefilter("ignore")
            return sobol.sample(salib_problem(d), n, calc_second_order=second_order,
                                scramble=True, seed=seed)
    raise SpecError(f"sampler.method = {method!r}: expected mc, lhs or saltelli")


def sample_seeds(seed: int, rows: int) -> np.ndarray:
    """Independent per-row seeds derived from the sweep seed (row i always gets the same)."""
    ss = np.random.SeedSequence(seed)
    return np.array([int(c.generate_state(1)[0]) for c in ss.spawn(rows)], dtype=np.int64)


def nominal_values(spec: SweepSpec) -> dict[str, float]:
    """The base set's value of each uncertain key (1 for scenario keys and for ishigami)."""
    if spec.model != "ieds":
        return {k: 1.0 for k in spec.keys}
    import warnings

    from ieds_plant.params import load_params

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flat = load_params(spec.params, warn=False).to_flat()
    return {k: float(flat.get(k, 1.0)) for k in spec.keys}


def sample_table(spec: SweepSpec, nominal: dict[str, float] | None = None) -> SampleTable:
    """Draw the spec's sample table."""
    nominal = nominal_values(spec) if nominal is None else nominal
    d = len(spec.parameters)
    u = unit_samples(spec.sampler, spec.samples, d, spec.seed, second_order=spec.second_order)
    vals = np.empty_like(u, dtype=float)
    for j, unc in enumerate(spec.parameters):
        vals[:, j] = unc.dist.ppf(u[:, j], nominal[unc.key])
    return SampleTable(tuple(spec.keys), vals, sample_seeds(spec.seed, len(u)), u)
