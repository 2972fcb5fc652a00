"""Campbell diagram data: excitation orders and critical speeds.

An excitation of order r (periods per motor revolution) at motor speed n [rpm] has frequency
``f = r n / 60`` [Hz]; it meets mode fn at the critical speed ``n* = 60 fn / r`` [rpm]. The paper
prints ``n* = 60 fn / (r Pn)`` but its listed speeds (61.53 and 218.56 rpm for order 11) are
60 fn / 11, so Pn drops out (docs/model.md).

Orders (all per motor revolution):

* 11 and 34: the paper's electromagnetic force-wave orders (Figure 5);
* 6 Pn: the 6th electrical harmonic (5th/7th current harmonics in dq), 24 for Pn = 4;
* z1: the stage-1 mesh (pinion on the motor shaft), 23;
* z3 / i1: the stage-2 mesh, with i1 the set's kinematic (base-radius) ratio of stage 1
  (30 / 3.077 = 9.75 for ``paper``, 30 / 3 = 10 for ``consistent``).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ieds_plant.errors import ParameterError
from ieds_plant.params import PlantParams

#: Upper end of the Campbell diagram's speed axis [rpm].
MAX_SPEED_RPM = 16_000.0
#: The paper's orders of Figure 5.
PAPER_ORDERS: tuple[int, ...] = (11, 34)
#: Critical speeds printed in the paper's text (section 2.3) [rpm], per mode 1-6; None = not
#: listed. 7828.73 for order 34 / mode 6 is 60·4436.3/34: it does not follow from Table 4's
#: 4319.99 Hz (60·4319.99/34 = 7623.51).
PAPER_CRITICAL_SPEEDS_RPM: dict[str, tuple[float | None, ...]] = {
    "11": (61.53, 218.56, 2503.20, 6080.13, 9663.55, None),
    "34": (19.90, 70.72, 809.27, 1967.10, 3126.44, 7828.73),
}


@dataclass(frozen=True)
class ExcitationOrder:
    """One excitation order of the Campbell diagram.

    Attributes:
        key: JSON key, the order as a string (``"11"``, ``"9.74779"``).
        order: periods per motor revolution [1/rev].
        label: human-readable source(s) of the order.
    """

    key: str
    order: float
    label: str


def order_key(order: float) -> str:
    """The JSON key of an order: 6 significant digits, no trailing zeros (``11``, ``9.74779``)."""
    return f"{order:.6g}"


def excitation_orders(params: PlantParams) -> tuple[ExcitationOrder, ...]:
    """The Campbell orders of a parameter set, ascending; equal orders are merged.

    Args:
        params: plant parameters (pole pairs, tooth counts, stage-1 base radii).

    Returns:
        Orders 11 and 34 (paper), 6 Pn (6th electrical), z1 (stage-1 mesh), z3 / i1_kin
        (stage-2 mesh, kinematic stage-1 ratio of the set).
    """
    pn = params.motor.pole_pairs
    raw = [(11.0, "11th (paper)"), (34.0, "34th (paper)"),
           (6.0 * pn, f"{6 * pn}th = 6th electrical (Pn = {pn})"),
           (float(params.stage1.z_p), f"stage-1 mesh (z1 = {params.stage1.z_p})"),
           (params.stage2.z_p / params.stage1.radius_ratio,
            f"stage-2 mesh (z3/i1 = {params.stage2.z_p}/{params.stage1.radius_ratio:.4f})")]
    merged: dict[str, ExcitationOrder] = {}
    for order, label in sorted(raw):
        key = order_key(order)
        if key in merged:
            merged[key] = ExcitationOrder(key, merged[key].order, f"{merged[key].label}; {label}")
        else:
            merged[key] = ExcitationOrder(key, order, label)
    return tuple(merged.values())


def critical_speed_rpm(frequency_hz: float | np.ndarray, order: float) -> float | np.ndarray:
    """Critical speed ``n* = 60 fn / r`` [rpm] of mode(s) ``frequency_hz`` [Hz] and order r.

    Raises:
        ParameterError: the order is not a positive finite number.
    """
    if not (isinstance(order, (int, float)) and math.isfinite(order) and order > 0):
        raise ParameterError(f"excitation order must be a positive number [1/rev], got {order!r}")
    speed_rpm = 60.0 * np.asarray(frequency_hz, dtype=float) / order
    return float(speed_rpm) if speed_rpm.ndim == 0 else speed_rpm


def critical_speeds_rpm(frequencies_hz: Sequence[float],
                        orders: Sequence[ExcitationOrder]) -> dict[str, list[float]]:
    """Critical speeds of every mode for every order.

    Args:
        frequencies_hz: natural frequencies, shape (n_modes,) [Hz].
        orders: the excitation orders.

    Returns:
        ``{order.key: [n*_mode1, ..., n*_moden]}`` [rpm].
    """
    f = np.asarray(frequencies_hz, dtype=float)
    return {o.key: [float(v) for v in critical_speed_rpm(f, o.order)] for o in orders}
