"""One way to read and check a YAML parameter file (ROS-free).

Plant parameter sets, scenarios, the controller configuration, bench profiles, emulator
configurations and launch profiles are all YAML mappings checked the same way: the file is
read, parsed and must hold a mapping; unknown keys are refused with the allowed ones named;
numbers are finite and inside their range. Each caller passes its own error class, so a
scenario error stays a ``ScenarioError`` and the message names the file, the key and the value.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml


def read_yaml_mapping(path: str | Path, error: type[Exception], what: str = "file",
                      *, unwrap: Iterable[str] = (), ros_parameters: bool = False
                      ) -> dict[str, Any]:
    """The top-level mapping of a YAML file (an empty file is an empty mapping).

    Args:
        path: the file.
        error: the exception class raised on any failure (message starts with the path).
        what: what the file is, for messages (``"scenario"``, ``"bench profile"``).
        unwrap: keys that may wrap the mapping: a file whose only key is one of them is
            unwrapped.
        ros_parameters: the wrapped mapping is a ROS parameter file's node entry and must hold
            ``ros__parameters`` (``<node>: {ros__parameters: {...}}``), which is returned.

    Returns:
        A new dict.

    Raises:
        error: unreadable file, invalid YAML or a top level that is not a mapping.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{p}: cannot read the {what}: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f"{p}: invalid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise error(f"{p}: top level must be a mapping, got {type(data).__name__}")
    for key in unwrap:
        if key in data and len(data) == 1:
            inner = data[key]
            if ros_parameters:
                if not isinstance(inner, Mapping) or "ros__parameters" not in inner:
                    raise error(f"{p}: {key} must hold 'ros__parameters'")
                inner = inner["ros__parameters"]
            if inner is not None and not isinstance(inner, Mapping):
                raise error(f"{p}: {key} must hold a mapping")
            return dict(inner or {})
    return dict(data)


def check_keys(data: Mapping[str, Any], allowed: Iterable[str], error: type[Exception],
               where: str) -> None:
    """Refuse keys outside ``allowed`` (the message lists the allowed keys).

    Raises:
        error: ``"<where>: unknown key 'k' (allowed: a, b, c)"``.
    """
    allowed_set = set(allowed)
    for key in data:
        if key not in allowed_set:
            raise error(f"{where}: unknown key {key!r} (allowed: "
                        f"{', '.join(sorted(allowed_set))})")


def check_number(key: str, value: Any, lo: float, hi: float, error: type[Exception],
                 where: str = "") -> float:
    """A finite number (not a bool) in ``[lo, hi]``.

    Returns:
        ``value`` as float.

    Raises:
        error: ``"<where> <key> = <value>: must be a number in [lo, hi]"``.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
        math.isfinite(value) and lo <= value <= hi
    ):
        prefix = f"{where} " if where else ""
        raise error(f"{prefix}{key} = {value!r}: must be a number in [{lo:g}, {hi:g}]")
    return float(value)
