"""One way to read and check a YAML parameter file (ROS-free).

Plant parameter sets, scenarios, the controller configuration, bench profiles, emulator
configurations and launch profiles are all YAML mappings checked the same way: the file is
read, parsed and must hold a mapping; unknown keys are refused with the allowed ones named;
numbers are finite and inside their range. Each caller passes its own error class, so a
scenario error stays a ``ScenarioError`` and the message names the file, the key and the value.
"""
from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

#: libyaml's parser where the wheel has it (about 6x faster than PyYAML's own on this project's
#: files, the same documents: the resolver is the same Python code for both).
_LOADER: type = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` of ``text`` with libyaml's parser where available.

    Raises:
        yaml.YAMLError: invalid YAML.
    """
    return yaml.load(text, Loader=_LOADER)  # noqa: S506 - a safe loader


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
        data = load_yaml(text)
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


def packaged_names(folder: Path) -> list[str]:
    """The names of the packaged YAML files in ``folder`` (``<name>.yaml``), sorted."""
    return sorted(p.stem for p in folder.glob("*.yaml"))


def packaged_or_path(spec: str | os.PathLike[str], folder: Path) -> Path | None:
    """The YAML file ``spec`` names: a file path as it is, else the packaged
    ``folder/<spec>.yaml``.

    Returns:
        The file, or None when ``spec`` is neither (the caller raises its own error, naming
        :func:`packaged_names`).
    """
    path = Path(spec)
    if path.is_file():
        return path
    packaged = folder / f"{spec}.yaml"
    return packaged if packaged.is_file() else None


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


def check_field(obj: Any, f: dataclasses.Field[Any], error: type[Exception]) -> None:
    """Type and range check of one field of a frozen parameter dataclass, normalising it.

    The field's ``metadata`` may hold ``unit``, ``lo``, ``hi``, ``lo_open`` and ``choices``
    (plant parameter sets and the controller configuration declare their fields so). A bool
    default needs a bool, a str default a str (one of ``choices``); a number may come as text
    (YAML 1.1 reads ``1.2e5`` as a string), becomes an int for an int default and a float
    otherwise, must be finite and inside ``[lo, hi]`` (``lo`` excluded with ``lo_open``).

    Raises:
        error: ``"<Class>.<field> ..."`` naming the value and the rule it breaks.
    """
    val = getattr(obj, f.name)
    where = f"{type(obj).__name__}.{f.name}"
    md = f.metadata
    if isinstance(f.default, bool):
        if not isinstance(val, bool):
            raise error(f"{where} must be true or false, got {val!r}")
        return
    if isinstance(f.default, str):
        if not isinstance(val, str):
            raise error(f"{where} must be a string, got {val!r}")
        if md.get("choices") and val not in md["choices"]:
            raise error(f"{where} = {val!r} is not one of {', '.join(md['choices'])}")
        return
    if val is None and f.default is None:
        return
    unit = md.get("unit", "")
    if isinstance(val, str):
        try:
            val = float(val)
        except ValueError:
            raise error(f"{where} must be a number [{unit}], got {val!r}") from None
    if isinstance(f.default, int):
        if isinstance(val, float) and val.is_integer():
            val = int(val)
        if not isinstance(val, int) or isinstance(val, bool):
            raise error(f"{where} must be an integer, got {val!r}")
    elif isinstance(val, bool) or not isinstance(val, (int, float)):
        raise error(f"{where} must be a number [{unit}], got {val!r}")
    else:
        val = float(val)
    object.__setattr__(obj, f.name, val)
    if not math.isfinite(val):
        raise error(f"{where} must be finite, got {val!r}")
    lo, hi = md.get("lo"), md.get("hi")
    if lo is not None and (val < lo or (md.get("lo_open") and val == lo)):
        op = ">" if md.get("lo_open") else ">="
        raise error(f"{where} = {val!r} {unit} is out of range: must be {op} {lo}")
    if hi is not None and val > hi:
        raise error(f"{where} = {val!r} {unit} is out of range: must be <= {hi}")


def parse_pairs(items: Iterable[str], what: str, error: type[Exception], *,
                percent_as_factor: bool = False) -> dict[str, float]:
    """``["key=1.5", ...]`` -> ``{"key": 1.5}`` (blank items ignored).

    Args:
        items: ``NAME=NUMBER`` strings (command-line options, string-array parameters).
        what: the option or parameter, for the message.
        error: the exception class to raise.
        percent_as_factor: ``key=-5%`` means the factor 0.95 (scale options).

    Raises:
        error: an item without ``=`` or with a non-numeric value (names it).
    """
    out: dict[str, float] = {}
    for item in items:
        item = str(item).strip()
        if not item:
            continue
        key, eq, val = item.partition("=")
        try:
            if not eq or not key.strip():
                raise ValueError
            val = val.strip()
            if percent_as_factor and val.endswith("%"):
                out[key.strip()] = 1.0 + float(val[:-1]) / 100.0
            else:
                out[key.strip()] = float(val)
        except ValueError:
            raise error(f"{what}: {item!r} must be NAME=NUMBER") from None
    return out
