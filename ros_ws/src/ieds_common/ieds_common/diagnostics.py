"""``/diagnostics`` content, serialized without rclpy (ROS-free).

:func:`diagnostic_array_cdr` writes a ``diagnostic_msgs/DiagnosticArray`` with one status as
raw CDR: building the message objects took 0.7-1.5 ms once a second, which made a 1 kHz loop
miss 2-3 periods. The publisher itself is :class:`ieds_common.node.Diagnostics`.
"""
from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from typing import Any

from ieds_common.cdr import NS

#: DiagnosticStatus levels.
OK, WARN, ERROR, STALE = 0, 1, 2, 3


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
    sec, nsec = divmod(int(stamp_ns), NS)
    buf = bytearray(b"\x00\x01\x00\x00")
    buf.extend(struct.pack("<iI", sec, nsec))
    _cdr_string(buf, "")                               # header.frame_id
    buf.extend(b"\0" * (-(len(buf) - 4) % 4))
    buf.extend(struct.pack("<IB", 1, level & 0xFF))    # one status; its level
    _cdr_string(buf, name)
    _cdr_string(buf, message)
    _cdr_string(buf, hardware_id)
    buf.extend(b"\0" * (-(len(buf) - 4) % 4))
    buf.extend(struct.pack("<I", len(values)))
    for k, v in values.items():
        _cdr_string(buf, str(k))
        _cdr_string(buf, _fmt(v))
    return bytes(buf)


def json_safe(d: Mapping[str, Any]) -> dict[str, Any]:
    """NaN/inf -> None so ``json.dumps`` writes strict JSON."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in d.items()}
