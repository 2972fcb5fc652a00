"""Bench profile: one YAML file that says which bus, which DBC, which rates and which safety rules.

``load_profile(path)`` validates the file into a frozen :class:`BenchProfile`; every error names
the file, the key and the value. The profile is checked against its DBC (message names, FD-only
messages on a classic bus) and against the bus (the load of the configured cycle times must stay
under ``bus_load_limit_pct``). Any python-can interface name is accepted (unknown names give a
warning, since plugins add names; this package's ``ieds_local`` bus between processes of one
machine is one, :mod:`ieds_bench_bridge.can.localbus`), except ``udp_multicast``, which is
refused: it carries the frames as UDP multicast datagrams that leave the machine.

The profile's ``mapping`` (a file, an inline section, or none: the shipped DBC's) says which
message and signal serves each role of the bridge, in which unit, with which protection
(:mod:`ieds_bench_bridge.can.mapping`); the profile resolves it against the DBC at load, and its
:attr:`BenchProfile.specs` are the mapped messages in SI units.

Times are milliseconds in YAML (``*_ms`` keys) and seconds in the dataclasses (``*_s``).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import warnings as _warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from cantools.database.can import Database

from ieds_bench_bridge.can.busload import DEFAULT_LIMIT_PCT, BusLoadReport, check_bus_load
from ieds_bench_bridge.can.dbc import DEFAULT_DBC_PATH, MessageSpec, load_dbc
from ieds_bench_bridge.can.mapping import BenchMap, resolve_mapping
from ieds_bench_bridge.errors import BusLoadError, DbcError, MappingError, ProfileError
from ieds_common.paramfile import read_yaml_mapping

#: Directory of the example profiles and the DBC shipped with the package.
CONFIG_DIR = DEFAULT_DBC_PATH.parent
#: The mapping of the shipped DBC (a profile without ``mapping``).
DEFAULT_MAPPING_PATH = CONFIG_DIR / "ieds_bench_map.yaml"

#: Interfaces that are refused whatever python-can offers.
FORBIDDEN_INTERFACES = {
    "udp_multicast": "it sends every frame as a UDP multicast datagram that leaves the machine; "
    "use 'virtual' (one process), 'ieds_local' (processes of this machine) or socketcan on "
    "vcan/can0",
}
CAN_LOG_FORMATS = ("asc", "blf", "none")
PERIODIC_MODES = ("auto", "native", "loop", "bus", "thread")
# Keys of can.Bus that have their own profile key.
_RESERVED_BUS_OPTIONS = {"interface", "bustype", "channel", "bitrate", "fd", "data_bitrate"}
#: Without ``arming.required_feedback``: the messages of these roles must be fresh to arm.
REQUIRED_FEEDBACK_ROLES = ("motor_speed", "inverter_state", "wheel_speed")
#: Default feedback staleness: this many cycle times, but at least the floor [s].
STALE_CYCLES = 5
STALE_FLOOR_S = 0.020


def default_bench_map() -> BenchMap:
    """The mapping of the shipped DBC (:data:`DEFAULT_MAPPING_PATH`, drivetrain defaults)."""
    return _map_for(DEFAULT_DBC_PATH.resolve(), None, None, 8.5, None)


class ProfileWarning(UserWarning):
    """A profile is usable but suspicious (e.g. an interface python-can does not list)."""


@functools.lru_cache(maxsize=16)
def dbc_for(dbc_path: Path) -> Database:
    """The DBC at ``dbc_path`` (loaded once per process; its mapping states the protection)."""
    return load_dbc(dbc_path, bench_rules=False)


@functools.lru_cache(maxsize=32)
def _map_for(dbc_path: Path, mapping_path: Path | None, inline: str | None, gear_ratio: float,
             wheel_radius_m: float | None) -> BenchMap:
    import json

    if inline is not None:
        raw, source = json.loads(inline), "mapping (inline)"
    else:
        path = mapping_path or DEFAULT_MAPPING_PATH
        raw, source = read_yaml_mapping(path, MappingError, "mapping"), str(path)
    try:
        return resolve_mapping(raw, dbc_for(dbc_path), gear_ratio=gear_ratio,
                               wheel_radius_m=wheel_radius_m, source=source)
    except MappingError as exc:
        where = "mapping (inline)" if inline is not None else f"mapping {Path(source).name}"
        raise MappingError(f"{where}: {exc}") from None


def known_interfaces() -> frozenset[str]:
    """Interface names python-can knows on this machine (built-ins and plugins)."""
    import can  # only for the list of names; no bus is opened here

    return frozenset(can.VALID_INTERFACES)


def _seconds(key: str, value_s: Any, upper_s: float) -> float:
    """Check a time given in seconds whose profile key is in milliseconds."""
    if isinstance(value_s, bool) or not isinstance(value_s, (int, float)):
        raise ProfileError(f"{key} = {value_s!r}: must be a number of milliseconds")
    if not (math.isfinite(value_s) and 0 < value_s <= upper_s):
        raise ProfileError(
            f"{key} = {value_s * 1e3:g}: must be finite, > 0 and <= {upper_s * 1e3:g} ms"
        )
    return float(value_s)


def _positive(key: str, value: Any, *, upper: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProfileError(f"{key} = {value!r}: must be a number")
    if not (math.isfinite(value) and value > 0 and (upper is None or value <= upper)):
        bound = f" and <= {upper:g}" if upper is not None else ""
        raise ProfileError(f"{key} = {value!r}: must be finite, > 0{bound}")
    return float(value)


@dataclass(frozen=True)
class ArmingRules:
    """When ``arm()`` is allowed.

    Attributes:
        required_feedback: feedback messages that must be fresh (a profile that does not list
            them, or an empty tuple: the messages of the motor speed, the inverter state and
            the wheel speed, :data:`REQUIRED_FEEDBACK_ROLES`; on the shipped DBC MC_Feedback1,
            MC_Status and DYN_Feedback).
        max_torque_nm: largest |commanded torque| at the moment of arming [N·m] (no torque step
            into an armed drive).
        require_no_fault: refuse while the motor controller or dynamometer reports a fault.
    """

    required_feedback: tuple[str, ...] = ()
    max_torque_nm: float = 1.0
    require_no_fault: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.required_feedback, tuple) or not all(
            isinstance(n, str) for n in self.required_feedback
        ):
            raise ProfileError(
                f"arming.required_feedback = {self.required_feedback!r}: must be message names"
            )
        mt = self.max_torque_nm
        if isinstance(mt, bool) or not isinstance(mt, (int, float)) or not (
            math.isfinite(mt) and mt >= 0
        ):
            raise ProfileError(f"arming.max_torque_nm = {mt!r}: must be finite and >= 0")
        if not isinstance(self.require_no_fault, bool):
            raise ProfileError(
                f"arming.require_no_fault = {self.require_no_fault!r}: must be true or false"
            )


@dataclass(frozen=True)
class BenchProfile:
    """A validated bench profile.

    Attributes:
        name: label for logs and diagnostics.
        interface: python-can interface name (``virtual``, ``socketcan``, ``pcan``, ...).
        channel: python-can channel (``can0``, ``PCAN_USBBUS1``, a virtual channel name, ...).
        bitrate: nominal bit rate [bit/s].
        fd: CAN FD bus (all frames go out as FD frames).
        data_bitrate: CAN FD data bit rate [bit/s] (None on classic CAN).
        brs: FD frames switch to the data bit rate.
        dbc_path: the DBC.
        cycle_times_s: cycle time per message that is on the bus (both directions) [s].
        watchdog_age_s: a ROS command older than this falls back to zero torque and disarms [s].
        staleness_s: age after which each received message counts as stale [s].
        arming: arming rules.
        bus_load_limit_pct: refuse cycle times above this bus load [%].
        gear_ratio: overall reducer ratio, converts motor-side load torque to the dynamometer.
        pole_pairs: motor pole pairs (electrical speed = pole_pairs * mechanical speed).
        max_counter_delta: largest accepted alive-counter step (lost frames tolerated + 1).
        can_log: CAN log format beside the bag (``asc``, ``blf`` or ``none``).
        periodic: which path sends and receives the frames. ``native``: the compiled engine's
            thread (:mod:`~ieds_bench_bridge.can.native`); ``auto``: ``native`` where the
            engine is built and reaches the interface (socketcan, ieds_local, the one-process
            emulated bench), else ``loop``; ``loop``: one Python thread sends the due frames
            and receives (:class:`~ieds_bench_bridge.can.bus.HostLoop`); ``bus``: the bus's
            ``send_periodic`` beside a Notifier; ``thread``: a send thread of its own beside a
            Notifier (both :class:`~ieds_bench_bridge.can.bus.BenchBus`).
        bus_options: extra keyword arguments for ``can.Bus`` (e.g. FD bit timing of pcan).
        source: file the profile came from (None if built in code).
        mapping: the bench mapping: a YAML file, an inline mapping, or None (the shipped DBC's,
            :data:`DEFAULT_MAPPING_PATH`); :mod:`~ieds_bench_bridge.can.mapping`.
        wheel_radius_m: wheel radius, for speeds a mapping gives as km/h or m/s [m].
        bench_map: the resolved mapping (computed).
        bus_load: the bus load of ``cycle_times_s`` (computed).
        warnings: non-fatal findings (computed).
        notes: what this bench lacks (optional roles without a signal, or whose message is
            not on the bus), said at start (computed).
    """

    name: str
    interface: str
    channel: str | int
    bitrate: int
    cycle_times_s: Mapping[str, float]
    fd: bool = False
    data_bitrate: int | None = None
    brs: bool = True
    dbc_path: Path = DEFAULT_DBC_PATH
    watchdog_age_s: float = 0.050
    staleness_s: Mapping[str, float] = field(default_factory=dict)
    arming: ArmingRules = field(default_factory=ArmingRules)
    bus_load_limit_pct: float = DEFAULT_LIMIT_PCT
    gear_ratio: float = 8.5
    pole_pairs: int = 4
    max_counter_delta: int = 7
    can_log: str = "blf"
    periodic: str = "auto"
    bus_options: Mapping[str, Any] = field(default_factory=dict)
    source: Path | None = None
    mapping: str | Path | Mapping[str, Any] | None = None
    wheel_radius_m: float | None = None
    bench_map: BenchMap = field(default=None, init=False, compare=False)  # type: ignore[assignment]
    bus_load: BusLoadReport | None = field(default=None, init=False, compare=False)
    warnings: tuple[str, ...] = field(default=(), init=False, compare=False)
    notes: tuple[str, ...] = field(default=(), init=False, compare=False)

    def __post_init__(self) -> None:
        found: list[str] = []
        if not isinstance(self.name, str) or not self.name:
            raise ProfileError(f"name = {self.name!r}: must be a non-empty string")
        self._check_interface(found)
        if isinstance(self.channel, bool) or not isinstance(self.channel, (str, int)) or (
            isinstance(self.channel, str) and not self.channel
        ):
            raise ProfileError(f"channel = {self.channel!r}: must be a non-empty string or an int")
        if isinstance(self.bitrate, bool) or not isinstance(self.bitrate, int) or not (
            10_000 <= self.bitrate <= 1_000_000
        ):
            raise ProfileError(f"bitrate = {self.bitrate!r}: must be an int 10000..1000000 bit/s")
        if not isinstance(self.fd, bool):
            raise ProfileError(f"fd = {self.fd!r}: must be true or false")
        if not isinstance(self.brs, bool):
            raise ProfileError(f"brs = {self.brs!r}: must be true or false")
        if self.fd:
            dbr = self.data_bitrate
            if isinstance(dbr, bool) or not isinstance(dbr, int) or not (
                self.bitrate <= dbr <= 20_000_000
            ):
                raise ProfileError(
                    f"data_bitrate = {dbr!r}: a CAN FD bus needs an int "
                    f"{self.bitrate}..20000000 bit/s"
                )
        elif self.data_bitrate is not None:
            raise ProfileError(
                f"data_bitrate = {self.data_bitrate!r}: only for CAN FD (fd is false)"
            )
        object.__setattr__(self, "dbc_path", Path(self.dbc_path))
        self._resolve_mapping()
        specs = self.specs
        self._check_cycles(specs)
        self._check_roles_on_bus(found)
        self._check_timing(specs)
        self._check_arming()
        self._check_misc()
        try:
            report = check_bus_load(
                specs,
                self.cycle_times_s,
                bitrate=self.bitrate,
                fd=self.fd,
                data_bitrate=self.data_bitrate,
                brs=self.brs,
                limit_pct=self.bus_load_limit_pct,
            )
        except BusLoadError as exc:
            raise BusLoadError(f"cycle_times_ms: {exc}") from exc
        object.__setattr__(self, "bus_load", report)
        object.__setattr__(self, "warnings", tuple(found))
        for text in found:
            _warnings.warn(text, ProfileWarning, stacklevel=3)

    def _resolve_mapping(self) -> None:
        import json

        if self.wheel_radius_m is not None:
            _positive("drivetrain.wheel_radius_m", self.wheel_radius_m, upper=5.0)
        _positive("drivetrain.gear_ratio", self.gear_ratio)
        m = self.mapping
        inline = path = None
        if isinstance(m, Mapping):
            inline = json.dumps(m, sort_keys=True, default=str)
        elif m is not None:
            if not isinstance(m, (str, Path)) or not str(m):
                raise ProfileError(f"mapping = {m!r}: must be a file path, a mapping or null")
            path = Path(m).resolve()
        try:
            bench_map = _map_for(self.dbc_path.resolve(), path, inline, float(self.gear_ratio),
                                 self.wheel_radius_m)
        except DbcError as exc:
            raise ProfileError(f"dbc = {str(self.dbc_path)!r}: {exc}") from exc
        object.__setattr__(self, "bench_map", bench_map)
        if not self.arming.required_feedback:
            names = bench_map.messages_of(REQUIRED_FEEDBACK_ROLES)
            object.__setattr__(self, "arming", dataclasses.replace(
                self.arming, required_feedback=tuple(names)))

    def _check_interface(self, found: list[str]) -> None:
        if not isinstance(self.interface, str) or not self.interface:
            raise ProfileError(f"interface = {self.interface!r}: must be a python-can name")
        reason = FORBIDDEN_INTERFACES.get(self.interface)
        if reason is not None:
            raise ProfileError(f"interface = {self.interface!r} is refused: {reason}")
        if self.interface not in known_interfaces():
            found.append(
                f"interface = {self.interface!r} is not in python-can's list "
                f"({', '.join(sorted(known_interfaces()))}); can.Bus will decide"
            )

    def _check_cycles(self, specs: Mapping[str, MessageSpec]) -> None:
        cycles = self.cycle_times_s
        if not isinstance(cycles, Mapping) or not cycles:
            raise ProfileError(f"cycle_times_ms = {cycles!r}: must map message names to times")
        for name, cycle_s in cycles.items():
            if name not in specs:
                raise ProfileError(
                    f"cycle_times_ms.{name}: no such message in {self.dbc_path.name} "
                    f"(has: {', '.join(specs)})"
                )
            _seconds(f"cycle_times_ms.{name}", cycle_s, 10.0)
            if specs[name].is_fd and not self.fd:
                raise ProfileError(
                    f"cycle_times_ms.{name}: {name} is a CAN FD message "
                    f"({specs[name].length_bytes} bytes) but fd is false"
                )
        object.__setattr__(self, "cycle_times_s", MappingProxyType(dict(cycles)))

    def _check_roles_on_bus(self, found: list[str]) -> None:
        """What this bench lacks, said at start (:attr:`notes`): optional groups without a
        signal, or mapped to messages that are not on the bus (an FD-only message on the
        classic variant); a required role off the bus is a warning too (its value is NaN)."""
        from ieds_bench_bridge.can.mapping import ROLES, group_notes

        bm = self.bench_map
        cycles = self.cycle_times_s
        off: dict[str, set[str]] = {}
        required: list[str] = []
        for name, b in bm.bindings.items():
            if b.message in cycles:
                continue
            role = ROLES[name]
            if role.required:
                required.append(f"role {name} -> {b.message}.{b.signal}: {b.message} is not on "
                                f"the bus (no cycle time): {name} is NaN")
                continue
            group = name if role.group == "dyn_command" else role.group
            off.setdefault(group, set()).add(b.message)
        absent = set(bm.absent)
        for group in off:
            on = [r for r, x in ROLES.items() if (x.group == group or r == group)
                  and r in bm.bindings and bm.bindings[r].message in cycles]
            if not on:
                absent.add(group)
        found.extend(required)
        object.__setattr__(self, "notes", (*required, *group_notes(absent, off)))

    def _check_timing(self, specs: Mapping[str, MessageSpec]) -> None:
        _seconds("watchdog_age_ms", self.watchdog_age_s, 1.0)
        stale: dict[str, float] = {}
        for name, cycle_s in self.cycle_times_s.items():
            if not specs[name].is_command:
                stale[name] = max(STALE_CYCLES * cycle_s, STALE_FLOOR_S)
        if not isinstance(self.staleness_s, Mapping):
            raise ProfileError(f"staleness_ms = {self.staleness_s!r}: must map names to times")
        for name, age_s in self.staleness_s.items():
            if name not in stale:
                raise ProfileError(
                    f"staleness_ms.{name}: not a received message in cycle_times_ms "
                    f"(received: {', '.join(stale) or 'none'})"
                )
            stale[name] = _seconds(f"staleness_ms.{name}", age_s, 10.0)
            if stale[name] < self.cycle_times_s[name]:
                raise ProfileError(
                    f"staleness_ms.{name} = {age_s * 1e3:g}: shorter than its cycle time "
                    f"{self.cycle_times_s[name] * 1e3:g} ms"
                )
        object.__setattr__(self, "staleness_s", MappingProxyType(stale))

    def _check_arming(self) -> None:
        if not isinstance(self.arming, ArmingRules):
            raise ProfileError(f"arming = {self.arming!r}: must be an ArmingRules")
        for name in self.arming.required_feedback:
            if name not in self.staleness_s:
                raise ProfileError(
                    f"arming.required_feedback: {name!r} is not a received message in "
                    f"cycle_times_ms (received: {', '.join(self.staleness_s) or 'none'})"
                )

    def _check_misc(self) -> None:
        _positive("bus_load_limit_pct", self.bus_load_limit_pct, upper=100.0)
        _positive("drivetrain.gear_ratio", self.gear_ratio)
        if isinstance(self.pole_pairs, bool) or not isinstance(self.pole_pairs, int) or (
            self.pole_pairs < 1
        ):
            raise ProfileError(f"drivetrain.pole_pairs = {self.pole_pairs!r}: must be an int >= 1")
        mcd = self.max_counter_delta
        if isinstance(mcd, bool) or not isinstance(mcd, int) or not 1 <= mcd <= 14:
            raise ProfileError(f"max_counter_delta = {mcd!r}: must be an int 1..14")
        for name in self.cycle_times_s:
            prot = self.specs[name].protection
            if prot.counter is not None and mcd > prot.counter_modulo - 2:
                raise ProfileError(
                    f"max_counter_delta = {mcd}: message {name}'s alive counter "
                    f"{prot.counter} counts modulo {prot.counter_modulo}, so at most "
                    f"{prot.counter_modulo - 2}")
        if self.can_log not in CAN_LOG_FORMATS:
            raise ProfileError(f"can_log = {self.can_log!r}: must be one of {CAN_LOG_FORMATS}")
        if self.periodic not in PERIODIC_MODES:
            raise ProfileError(f"periodic = {self.periodic!r}: must be one of {PERIODIC_MODES}")
        if not isinstance(self.bus_options, Mapping):
            raise ProfileError(f"bus_options = {self.bus_options!r}: must be a mapping")
        clash = _RESERVED_BUS_OPTIONS & set(self.bus_options)
        if clash:
            raise ProfileError(
                f"bus_options.{sorted(clash)[0]}: set it with its own profile key instead"
            )
        object.__setattr__(self, "bus_options", MappingProxyType(dict(self.bus_options)))

    # ---- derived ----------------------------------------------------------------------------

    def with_changes(self, **changes: Any) -> BenchProfile:
        """A copy with some fields changed (validated again), e.g. a unique virtual channel."""
        return dataclasses.replace(self, **changes)

    @property
    def specs(self) -> Mapping[str, MessageSpec]:
        """Message specs of the profile's DBC under its mapping (protection, SI units)."""
        return self.bench_map.specs

    @property
    def db(self) -> Database:
        """The profile's DBC (cantools)."""
        return dbc_for(self.dbc_path.resolve())

    def codec(self) -> Any:
        """A :class:`~ieds_bench_bridge.can.codec.BenchCodec` of this bench (its mapping's
        protection and SI units, its counter window)."""
        from ieds_bench_bridge.can.codec import BenchCodec

        return BenchCodec(db=self.db, specs=self.specs, max_counter_delta=self.max_counter_delta)

    @property
    def sent_by_host(self) -> tuple[str, ...]:
        """Configured messages the bridge sends."""
        return tuple(n for n in self.cycle_times_s if self.specs[n].is_command)

    @property
    def received_by_host(self) -> tuple[str, ...]:
        """Configured messages the bridge receives."""
        return tuple(n for n in self.cycle_times_s if not self.specs[n].is_command)


_TOP_KEYS = {
    "name", "interface", "channel", "bitrate", "fd", "data_bitrate", "brs", "dbc",
    "cycle_times_ms", "watchdog_age_ms", "staleness_ms", "arming", "bus_load_limit_pct",
    "drivetrain", "max_counter_delta", "can_log", "periodic", "bus_options", "mapping",
}
_ARMING_KEYS = {"required_feedback", "max_torque_nm", "require_no_fault"}
_DRIVETRAIN_KEYS = {"gear_ratio", "pole_pairs", "wheel_radius_m"}


def _ms_map(key: str, value: Any) -> dict[str, float]:
    if not isinstance(value, Mapping):
        raise ProfileError(f"{key} = {value!r}: must map message names to milliseconds")
    out = {}
    for name, ms in value.items():
        out[str(name)] = _positive(f"{key}.{name}", ms) / 1000.0
    return out


def _submap(raw: Mapping[str, Any], key: str, allowed: set[str]) -> Mapping[str, Any]:
    sub = raw.get(key) or {}
    if not isinstance(sub, Mapping):
        raise ProfileError(f"{key} = {sub!r}: must be a mapping")
    _refuse_unknown_keys(sub, allowed, f"{key}.")
    return sub


def _refuse_unknown_keys(raw: Mapping[str, Any], allowed: set[str], prefix: str = "") -> None:
    extra = set(raw) - allowed
    if extra:
        raise ProfileError(
            f"{prefix}{sorted(extra)[0]}: unknown key (allowed: {', '.join(sorted(allowed))})"
        )


def _resolve_file(key: str, value: Any, base: Path | None) -> Path:
    if not isinstance(value, str) or not value:
        raise ProfileError(f"{key} = {value!r}: must be a file path or null")
    path = Path(value).expanduser()
    if path.is_absolute():
        candidates = [path]
    else:
        candidates = ([base / path] if base is not None else []) + [CONFIG_DIR / path]
    for cand in candidates:
        if cand.is_file():
            return cand
    raise ProfileError(
        f"{key} = {value!r}: no such file (looked in {', '.join(str(c) for c in candidates)})"
    )


def _resolve_dbc(value: Any, base: Path | None) -> Path:
    return DEFAULT_DBC_PATH if value is None else _resolve_file("dbc", value, base)


def _resolve_mapping_key(value: Any, base: Path | None) -> Path | Mapping[str, Any] | None:
    if value is None or isinstance(value, Mapping):
        return value
    return _resolve_file("mapping", value, base)


def profile_from_mapping(raw: Mapping[str, Any], *, source: Path | None = None) -> BenchProfile:
    """Validate a parsed profile mapping (the YAML document).

    Args:
        raw: the mapping.
        source: the file it came from (relative DBC paths are resolved beside it).

    Returns:
        The profile.

    Raises:
        ProfileError: invalid key or value (BusLoadError if the rates do not fit the bus).
    """
    if not isinstance(raw, Mapping):
        raise ProfileError(f"the profile must be a mapping, got {type(raw).__name__}")
    _refuse_unknown_keys(raw, _TOP_KEYS)
    for key in ("interface", "channel", "bitrate", "cycle_times_ms"):
        if key not in raw:
            raise ProfileError(f"{key}: missing")
    arming_raw = _submap(raw, "arming", _ARMING_KEYS)
    drive_raw = _submap(raw, "drivetrain", _DRIVETRAIN_KEYS)
    base = source.parent if source is not None else None
    required = arming_raw.get("required_feedback", [])
    if not isinstance(required, list):
        raise ProfileError(f"arming.required_feedback = {required!r}: must be a list of names")
    arming = ArmingRules(
        required_feedback=tuple(required),
        max_torque_nm=arming_raw.get("max_torque_nm", 1.0),
        require_no_fault=arming_raw.get("require_no_fault", True),
    )
    watchdog_ms = raw.get("watchdog_age_ms", 50)
    kwargs: dict[str, Any] = {
        "name": raw.get("name", source.stem if source is not None else "profile"),
        "interface": raw["interface"],
        "channel": raw["channel"],
        "bitrate": raw["bitrate"],
        "fd": raw.get("fd", False),
        "data_bitrate": raw.get("data_bitrate"),
        "brs": raw.get("brs", True),
        "dbc_path": _resolve_dbc(raw.get("dbc"), base),
        "cycle_times_s": _ms_map("cycle_times_ms", raw["cycle_times_ms"]),
        "watchdog_age_s": _positive("watchdog_age_ms", watchdog_ms) / 1000.0,
        "staleness_s": _ms_map("staleness_ms", raw.get("staleness_ms") or {}),
        "arming": arming,
        "bus_load_limit_pct": raw.get("bus_load_limit_pct", DEFAULT_LIMIT_PCT),
        "gear_ratio": drive_raw.get("gear_ratio", 8.5),
        "pole_pairs": drive_raw.get("pole_pairs", 4),
        "max_counter_delta": raw.get("max_counter_delta", 7),
        "can_log": raw.get("can_log", "blf"),
        "periodic": raw.get("periodic", "auto"),
        "bus_options": raw.get("bus_options") or {},
        "source": source,
        "mapping": _resolve_mapping_key(raw.get("mapping"), base),
        "wheel_radius_m": drive_raw.get("wheel_radius_m"),
    }
    return BenchProfile(**kwargs)


def load_profile(path: str | Path) -> BenchProfile:
    """Load and validate a bench profile (YAML).

    Args:
        path: the YAML file; a bare name such as ``bench_virtual.yaml`` is also looked up in
            the package's config directory.

    Returns:
        The profile.

    Raises:
        ProfileError: unreadable file, bad YAML, invalid key or value (message: file, key, value).
        BusLoadError: the configured rates exceed the bus load limit (message names the file).
    """
    p = Path(path).expanduser()
    if not p.is_file() and not p.is_absolute() and (CONFIG_DIR / p).is_file():
        p = CONFIG_DIR / p
    raw = read_yaml_mapping(p, ProfileError, "profile")
    try:
        return profile_from_mapping(raw, source=p.resolve())
    except BusLoadError as exc:
        raise BusLoadError(f"{p}: {exc}") from exc
    except ProfileError as exc:
        raise ProfileError(f"{p}: {exc}") from exc
