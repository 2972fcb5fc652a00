"""Stamps of the bench's state sets: the de-jittered host receive time and the
hardware-stamp message. No ROS.

:class:`StampSmoother` gives each state set the lower envelope of its receive times, one set
period apart, so the controller sees even periods and batches join into a continuous waveform;
:class:`TimeReferenceBuffer` keeps the rest -- the interface's own stamp and the raw host
receive time -- in a ``sensor_msgs/TimeReference`` (docs/can.md, "Stamps").
"""
from __future__ import annotations

import struct

from ieds_common import cdr, stats

NS = cdr.NS


class TimeReferenceBuffer:
    """A pre-serialized sensor_msgs/TimeReference (CDR, little endian) with a fixed ``source``
    and ``header.frame_id = "host_rx_ns=<19 digits>"``: three stamps are patched per message
    instead of building a message."""

    FRAME_ID = "host_rx_ns=" + "0" * 19

    def __init__(self, source: str) -> None:
        buf = bytearray(b"\x00\x01\x00\x00")         # encapsulation: CDR little endian
        buf += struct.pack("<iI", 0, 0)               # header.stamp at offset 4
        fid = self.FRAME_ID.encode() + b"\x00"
        buf += struct.pack("<I", len(fid))
        self.host_offset = len(buf) + len("host_rx_ns=")
        buf += fid                                    # header.frame_id
        buf += b"\x00" * ((-(len(buf) - 4)) % 4)       # align 4 (relative to the payload)
        self.time_ref_offset = len(buf)
        buf += struct.pack("<iI", 0, 0)               # time_ref
        raw = source.encode() + b"\x00"
        buf += struct.pack("<I", len(raw)) + raw      # source
        self.buf = buf

    def bytes_for(self, stamp_ns: int, time_ref_ns: int, host_rx_ns: int = 0) -> bytes:
        """The message with ``header.stamp``, ``time_ref`` and the host receive time in
        ``header.frame_id`` [ns since the epoch]."""
        pack = struct.pack_into
        pack("<iI", self.buf, 4, *divmod(int(stamp_ns), NS))
        pack("<iI", self.buf, self.time_ref_offset, *divmod(int(time_ref_ns), NS))
        digits = f"{int(host_rx_ns) % 10**19:019d}".encode()
        self.buf[self.host_offset:self.host_offset + 19] = digits
        return bytes(self.buf)


class StampSmoother:
    """De-jittered stamps for a periodic stream: the lower envelope of the receive times.

    A frame is received some (non-negative, jittery) delay after it was sent, every period.
    Each stamp is the previous stamp plus the periods elapsed (counted by the caller from the
    alive counter, not guessed from jittery times), pulled towards the receive
    time: at once when the frame came *earlier* than expected (less delay: the new envelope),
    by ``alpha`` of the error when it came later (follows a slower sender clock), and reset to
    the receive time after a gap of more than ``resync_periods`` of error. Stamps are never
    later than the receive time and strictly increasing.

    Args:
        period_ns: nominal period [ns].
        alpha: share of a positive error taken per sample.
        resync_periods: an error larger than this many periods restarts at the receive time.
    """

    def __init__(self, period_ns: int, alpha: float = 0.02, resync_periods: float = 5.0) -> None:
        self.period_ns = int(period_ns)
        self.alpha = float(alpha)
        self.resync_ns = int(resync_periods * period_ns)
        self.last: int | None = None
        self.resyncs = 0
        self.correction = stats.RingStats()     # receive time - stamp [ns]

    def update(self, host_ns: int, periods: int = 1) -> int:
        """The stamp of a sample received at ``host_ns``, ``periods`` after the previous one
        (from the senders' alive counters: lost samples count)."""
        last = self.last
        if last is None:
            stamp = host_ns
        else:
            expected = last + max(1, int(periods)) * self.period_ns
            err = host_ns - expected
            if abs(err) > self.resync_ns:
                stamp = host_ns
                self.resyncs += 1
            elif err <= 0:
                stamp = host_ns
            else:
                stamp = expected + int(self.alpha * err)
            stamp = max(stamp, last + 1)
        self.last = stamp
        self.correction.add(host_ns - stamp)
        return stamp
