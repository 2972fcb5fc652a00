"""Shared fixtures of the controller tests."""
from __future__ import annotations

import warnings

import pytest

from ieds_plant.params import load_params
from ieds_plant.reduction import Reduction2Dof, reduce_2dof


@pytest.fixture(scope="session")
def red_paper() -> Reduction2Dof:
    """The 2-DOF reduction of the ``paper`` set with the radius ratios (Table 2, eq. 22-23)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return reduce_2dof(load_params("paper"), use_tooth_ratio=False)
