"""``/diagnostics`` content, serialized without rclpy (ROS-free).

- :func:`diagnostic_statuses_cdr` writes a ``diagnostic_msgs/DiagnosticArray`` with any number
  of statuses as raw CDR (:func:`diagnostic_array_cdr`: the one-status form): building the
  message objects took 0.7-1.5 ms once a second, which made a 1 kHz loop miss 2-3 periods.
- :class:`ComponentStatus`: one ``DiagnosticStatus`` (name, hardware_id, level, message,
  key-values) as a frozen dataclass.
- :class:`DiagnosticsBoard`: the components of one node (``dds_loop``, ``can_bus``, ...). It
  keeps the last status of each, turns a component whose update is overdue to STALE, and
  reports a :class:`Transition` only when a component's level or message class changes, so a
  node logs one line per state change and never one per update. Log lines of a component are
  rate-limited (at most one per ``log_interval_s``, escalations to a higher level than the last
  line's excepted; the next line says how many were held back, and a component whose lines
  were held back gets one line with its current state once the interval has passed).

The publisher is :class:`ieds_common.node.Diagnostics` (the only rclpy part).
"""
from __future__ import annotations

import math
import re
import struct
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ieds_common.cdr import NS

#: DiagnosticStatus levels (``diagnostic_msgs/DiagnosticStatus``).
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES: Mapping[int, str] = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
#: Default hardware id of a simulated component.
SIM_HARDWARE_ID = "ieds-sim"


def _cdr_string(buf: bytearray, text: str) -> None:
    buf.extend(b"\0" * (-(len(buf) - 4) % 4))        # align 4 (after the encapsulation)
    raw = text.encode("utf-8")
    buf.extend(struct.pack("<I", len(raw) + 1))
    buf.extend(raw)
    buf.append(0)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


@dataclass(frozen=True)
class ComponentStatus:
    """One ``diagnostic_msgs/DiagnosticStatus``.

    Attributes:
        name: the status name, ``<node>/<component>`` (e.g. ``ieds/bridge_node/can_bus``).
        hardware_id: what the component is (``can0``, a bag path, ``ieds-sim``).
        level: :data:`OK`, :data:`WARN`, :data:`ERROR` or :data:`STALE`.
        message: one line of text.
        values: key -> value; floats go out with 6 significant digits, the rest as ``str``.
    """

    name: str
    hardware_id: str
    level: int
    message: str
    values: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.level not in LEVEL_NAMES:
            raise ValueError(f"diagnostic level must be 0..3 (OK, WARN, ERROR, STALE); "
                             f"got {self.level!r} for {self.name!r}")
        if not self.name:
            raise ValueError("a diagnostic status needs a name")

    @property
    def level_name(self) -> str:
        """``OK`` | ``WARN`` | ``ERROR`` | ``STALE``."""
        return LEVEL_NAMES[self.level]


def diagnostic_statuses_cdr(stamp_ns: int, statuses: Iterable[ComponentStatus]) -> bytes:
    """A ``diagnostic_msgs/DiagnosticArray`` of several statuses as CDR bytes (little endian).

    Args:
        stamp_ns: header stamp [ns]; frame_id is empty.
        statuses: the statuses, in this order.

    Returns:
        The serialized message (what ``rclpy.serialization.serialize_message`` writes, up to
        the padding bytes it leaves uninitialised).
    """
    sts = list(statuses)
    sec, nsec = divmod(int(stamp_ns), NS)
    buf = bytearray(b"\x00\x01\x00\x00")
    buf.extend(struct.pack("<iI", sec, nsec))
    _cdr_string(buf, "")                               # header.frame_id
    buf.extend(b"\0" * (-(len(buf) - 4) % 4))
    buf.extend(struct.pack("<I", len(sts)))
    for st in sts:
        buf.append(st.level & 0xFF)                    # byte level: no alignment
        _cdr_string(buf, st.name)
        _cdr_string(buf, st.message)
        _cdr_string(buf, st.hardware_id)
        buf.extend(b"\0" * (-(len(buf) - 4) % 4))
        buf.extend(struct.pack("<I", len(st.values)))
        for k, v in st.values.items():
            _cdr_string(buf, str(k))
            _cdr_string(buf, _fmt(v))
    return bytes(buf)


def diagnostic_array_cdr(stamp_ns: int, level: int, name: str, message: str,
                         hardware_id: str, values: Mapping[str, Any]) -> bytes:
    """A ``diagnostic_msgs/DiagnosticArray`` with one status as CDR bytes (little endian).

    Args:
        stamp_ns: header stamp [ns]; frame_id is empty.
        level: DiagnosticStatus level (0 OK, 1 WARN, 2 ERROR, 3 STALE).
        name: the status name.
        message: the status message.
        hardware_id: the status hardware id.
        values: key -> value (floats with 6 significant digits, the rest ``str``).

    Returns:
        The serialized message.
    """
    return diagnostic_statuses_cdr(
        stamp_ns, [ComponentStatus(name, hardware_id, level, message, values)])


def json_safe(d: Mapping[str, Any]) -> dict[str, Any]:
    """NaN/inf -> None so ``json.dumps`` writes strict JSON."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in d.items()}


# --- the board: components of one node, transitions, staleness, rate-limited log lines ------

_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def message_class(message: str) -> str:
    """The message with its numbers replaced by ``#``: ``"no command for 2.3 ms"`` and
    ``"no command for 2.7 ms"`` are one state, ``"bus off"`` and ``"bus passive"`` two."""
    return _NUMBER.sub("#", message)


@dataclass(frozen=True)
class Transition:
    """A component's change of level or message class.

    Attributes:
        name: the component (short name, as given to :meth:`DiagnosticsBoard.update`).
        old_level: the level before (``None``: the component's first update).
        level: the new level.
        message: the new message.
        at_s: when [s] on the board's clock.
    """

    name: str
    old_level: int | None
    level: int
    message: str
    at_s: float


@dataclass(frozen=True)
class LogLine:
    """One line for the node's logger: ``level`` picks the severity (OK -> info, WARN and
    STALE -> warning, ERROR -> error)."""

    level: int
    text: str


class _Component:
    __slots__ = ("name", "full_name", "hardware_id", "stale_after_s", "level", "message",
                 "cls", "values", "updated_s", "updates", "last_line_s", "last_line_level",
                 "suppressed", "muted")

    def __init__(self, name: str, full_name: str, hardware_id: str,
                 stale_after_s: float | None, now: float) -> None:
        self.name = name
        self.full_name = full_name
        self.hardware_id = hardware_id
        self.stale_after_s = stale_after_s
        self.level = STALE
        self.message = "no update yet"
        self.cls = message_class(self.message)
        self.values: Mapping[str, Any] = {}
        self.updated_s = now          # staleness counts from the declaration
        self.updates = 0
        self.muted = False            # its state came from update_quiet: no line said it
        self.last_line_s = -math.inf
        self.last_line_level = OK
        self.suppressed = 0


class DiagnosticsBoard:
    """The diagnostic components of one node (ROS-free; see the module docstring).

    Args:
        prefix: the node's status prefix: a component ``can_bus`` is published as
            ``<prefix>/can_bus`` (e.g. ``ieds/bridge_node/can_bus``); empty: the name alone.
        hardware_id: default hardware id of the components.
        log_interval_s: at most one log line per component in this time [s]; lines held back
            are counted and the next line of the component says how many.
        clock: monotonic time [s] (``time.monotonic``; tests pass a fake clock).

    Use: :meth:`add` each component (optional; it sets the hardware id and ``stale_after_s``),
    :meth:`update` it whenever its state is known, then once per loop pass or period
    :meth:`check` (staleness), :meth:`statuses` (what to publish) and :meth:`log_lines` (what
    to log). :attr:`changed` says a transition happened since the last :meth:`statuses`, so the
    node publishes at once.
    """

    def __init__(self, prefix: str = "", hardware_id: str = SIM_HARDWARE_ID,
                 log_interval_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not log_interval_s >= 0.0:
            raise ValueError(f"log_interval_s must be >= 0; got {log_interval_s!r}")
        self.prefix = prefix.rstrip("/")
        self.hardware_id = hardware_id
        self.log_interval_s = float(log_interval_s)
        self.clock = clock
        self._comps: dict[str, _Component] = {}
        self._lines: list[LogLine] = []
        self.transitions: list[Transition] = []
        self.changed = False
        self._mute = False

    # ---- components ----------------------------------------------------------------------
    def full_name(self, name: str) -> str:
        """The published status name of component ``name``."""
        return f"{self.prefix}/{name}" if self.prefix else name

    def add(self, name: str, hardware_id: str | None = None,
            stale_after_s: float | None = None) -> None:
        """Declare a component (STALE ``no update yet`` until its first update).

        Args:
            name: short component name (``dds_loop``, ``can_bus``, ``recorder``...).
            hardware_id: its hardware id (default: the board's).
            stale_after_s: an update older than this [s] turns the component STALE with
                ``no update for X s``; ``None``: never stale.

        Raises:
            ValueError: an empty name or a non-positive ``stale_after_s``.
        """
        if not name:
            raise ValueError("a diagnostic component needs a name")
        if stale_after_s is not None and not stale_after_s > 0.0:
            raise ValueError(f"stale_after_s of {name!r} must be > 0; got {stale_after_s!r}")
        c = self._comps.get(name)
        hw = hardware_id if hardware_id is not None else self.hardware_id
        if c is None:
            self._comps[name] = _Component(name, self.full_name(name), hw, stale_after_s,
                                           self.clock())
        else:
            c.hardware_id, c.stale_after_s = hw, stale_after_s

    def set_hardware_id(self, name: str, hardware_id: str) -> None:
        """Change a component's hardware id (e.g. once the bus or the bag is open)."""
        self._comp(name).hardware_id = hardware_id

    def _comp(self, name: str) -> _Component:
        c = self._comps.get(name)
        if c is None:
            self.add(name)
            c = self._comps[name]
        return c

    @property
    def names(self) -> tuple[str, ...]:
        """The components' short names, in declaration order."""
        return tuple(self._comps)

    def level(self, name: str) -> int:
        """The current level of a component."""
        return self._comp(name).level

    def update(self, name: str, level: int, message: str, /, **values: Any
               ) -> Transition | None:
        """Set a component's state (undeclared components are added with the defaults).

        Args:
            name: the component.
            level: :data:`OK`, :data:`WARN`, :data:`ERROR` (or :data:`STALE`).
            message: one line; numbers in it may change without making a transition.
            **values: the key-values published with it (replace the previous ones).

        Returns:
            The :class:`Transition` if the level or the message class changed, else ``None``.

        Raises:
            ValueError: a level outside 0..3.
        """
        if level not in LEVEL_NAMES:
            raise ValueError(f"diagnostic level must be 0..3; got {level!r} for {name!r}")
        c = self._comp(name)
        now = self.clock()
        c.updated_s = now
        c.values = values
        first = c.updates == 0
        c.updates += 1
        return self._set(c, level, message, now, first)

    def update_quiet(self, name: str, level: int, message: str, /, **values: Any
                     ) -> Transition | None:
        """:meth:`update` without a log line for the transition, nor for the return to OK
        after it: a state another line already says (e.g. a bridge waiting for the bench's
        first frames, which its supervisor logs). ``/diagnostics`` has it as any other."""
        self._mute = True
        try:
            return self.update(name, level, message, **values)
        finally:
            self._mute = False

    def _set(self, c: _Component, level: int, message: str, now: float,
             first: bool) -> Transition | None:
        """Store the state; a transition (and its log line) if level or class changed."""
        cls = message_class(message)
        same = level == c.level and cls == c.cls
        c.message = message
        if same and not first:
            return None
        old = None if first else c.level
        c.level, c.cls = level, cls
        tr = Transition(c.name, old, level, message, now)
        self.transitions.append(tr)
        del self.transitions[:-100]
        self.changed = True
        # a component that starts OK says nothing, nor one muted or back to OK from a muted
        # state; every other transition is one line
        mute = self._mute
        back = c.muted and level == OK
        c.muted = mute
        if not (first and level == OK) and not mute and not back:
            self._line(c, tr, now)
        return tr

    def _text(self, c: _Component, tr: Transition) -> str:
        head = LEVEL_NAMES[tr.level] if tr.old_level in (None, tr.level) else (
            f"{LEVEL_NAMES[tr.old_level]} -> {LEVEL_NAMES[tr.level]}")
        return f"{c.name}: {head}: {tr.message}"

    def _allowed(self, c: _Component, level: int, now: float) -> bool:
        """One line per ``log_interval_s``, except that a level above the one of the
        component's last line (an escalation) always goes out at once."""
        return now - c.last_line_s >= self.log_interval_s or level > c.last_line_level

    def _emit(self, c: _Component, level: int, text: str, now: float) -> None:
        if c.suppressed:
            text += f" ({c.suppressed} more suppressed)"
        self._lines.append(LogLine(level, text))
        c.last_line_s, c.last_line_level, c.suppressed = now, level, 0

    def _line(self, c: _Component, tr: Transition, now: float) -> None:
        if self._allowed(c, tr.level, now):
            self._emit(c, tr.level, self._text(c, tr), now)
        else:
            c.suppressed += 1

    def event(self, name: str, level: int, text: str) -> bool:
        """A log line about a component that is not a state (a refused write, a bad frame),
        under the component's rate limit. Returns True if the line goes out now."""
        c = self._comp(name)
        now = self.clock()
        if self._allowed(c, level, now):
            self._emit(c, level, f"{c.name}: {text}", now)
            return True
        c.suppressed += 1
        return False

    # ---- once per pass / period ----------------------------------------------------------
    def check(self) -> list[Transition]:
        """Apply staleness and release held-back lines whose interval has passed.

        A component whose last update is older than its ``stale_after_s`` becomes STALE with
        ``no update for X s`` (its last values kept). Returns the transitions this made.
        """
        now = self.clock()
        out = []
        for c in self._comps.values():
            # (a component never updated is STALE "no update yet" already)
            if c.stale_after_s is not None and c.updates:
                age = now - c.updated_s
                if age > c.stale_after_s:
                    tr = self._set(c, STALE, f"no update for {age:.1f} s", now, False)
                    if tr is not None:
                        out.append(tr)
            if c.suppressed and now - c.last_line_s >= self.log_interval_s:
                # the state the component is in now, with the count of lines held back
                self._emit(c, c.level, f"{c.name}: {LEVEL_NAMES[c.level]}: {c.message}", now)
        return out

    def statuses(self) -> tuple[ComponentStatus, ...]:
        """Every component's status (after :meth:`check`), for one ``DiagnosticArray``;
        clears :attr:`changed`."""
        self.check()
        self.changed = False
        return tuple(ComponentStatus(c.full_name, c.hardware_id, c.level, c.message,
                                     c.values) for c in self._comps.values())

    def log_lines(self) -> list[LogLine]:
        """The log lines since the last call (one per transition, rate-limited), oldest
        first; the node emits them with its logger."""
        out, self._lines = self._lines, []
        return out

    def worst_level(self) -> int:
        """The highest level of all components (OK if there are none)."""
        return max((c.level for c in self._comps.values()), default=OK)
