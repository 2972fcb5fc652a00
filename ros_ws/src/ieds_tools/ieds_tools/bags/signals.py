"""The paper's Section 4.2 signals from a bag, each on its own time base, streaming.

From ``/ieds/drivetrain/joint_states`` (docs/interfaces.md):

- vehicle speed [km/h] = velocity[vehicle] * r_tyre * 3.6 (r_tyre = 0.315 m by default);
- motor speed [rpm] = velocity[motor] * 60 / (2 pi);
- half-shaft torque [N*m] = effort[wheel] (already the total of both half shafts, 2*Ta);
- motor torque Te [N*m] = effort[motor];
- vehicle acceleration [m/s^2]: the derivative of the vehicle speed by a Savitzky-Golay filter
  (a local quadratic least-squares fit over ``accel_window_s``, default 20 ms = 21 samples at
  1 kHz, evaluated at each sample: zero phase lag, noise above roughly 1.5/window ~ 50 Hz is
  attenuated while the 11 Hz first torsional mode passes). Non-uniform stamps are first
  interpolated onto a uniform grid at the median sample period, and the result back.

From ``/ieds/command/speed_reference``: the speed reference x [rad/s] and the scenario load y
[N*m]; from ``/ieds/motor/harmonic_current``: velocity[0] = omega_e [rad/s] (for the THD
fundamental). The full-rate batches (``current_abc_batch``, ``torque_batch``) are extracted only
over a time window (:func:`extract_waveforms`), never for the whole bag.

Times: header stamps (the measurement time), in seconds on the bag's axis ``(stamp - t0_ns)/1e9``
where ``t0_ns`` is 0 for sim-time bags (first stamp below 1000 s: the paper's windows, e.g.
2.0-2.5 s, then mean sim time) and the first joint_states stamp otherwise (wall/bench time).

Streaming and memory: messages are read one at a time and their CDR bytes buffered in blocks of
4096; a block whose messages all have the contract's fixed layout (same names and array lengths)
is decoded with numpy in one go (:class:`ieds_tools.bags.topics.FixedLayout`), any other
block message by message. Only the extracted float64 samples accumulate (a few MB for 10 min at
1 kHz); no decoded message is kept.
"""
from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from ieds_common.contract import v1_signal_in_v2
from ieds_common.errors import ContractError
from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader, RawBlock
from ieds_tools.errors import BagError

__all__ = [
    "BagSignals",
    "Series",
    "Waveform",
    "extract_signals",
    "extract_waveforms",
    "time_origin_ns",
    "vehicle_acceleration",
]



def paper_tyre_radius_m() -> float:
    """The rolling radius of the ``paper`` parameter set [m]: the bag tools' default, read from
    the parameters (ieds_plant/config/paper.yaml) rather than typed again."""
    from ieds_plant.params import load_params

    return float(load_params("paper", warn=False).vehicle.tyre_radius_m)


#: Default tyre radius of the bag tools [m] (:func:`paper_tyre_radius_m`).
R_TYRE_M = paper_tyre_radius_m()
SIM_TIME_LIMIT_NS = 1000 * 1_000_000_000  # stamps below this are sim time (t0 = 0)
BLOCK = 4096
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


@dataclass
class Series:
    """A sampled signal: times [s] on its bag's axis, values, unit."""

    t: np.ndarray
    v: np.ndarray
    unit: str = ""
    name: str = ""

    def __len__(self) -> int:
        return int(self.t.size)

    def window(self, t0: float | None, t1: float | None) -> Series:
        m = np.ones(self.t.shape, dtype=bool)
        if t0 is not None:
            m &= self.t >= t0
        if t1 is not None:
            m &= self.t <= t1
        return Series(self.t[m], self.v[m], self.unit, self.name)

    def shifted(self, dt_s: float) -> Series:
        return Series(self.t + dt_s, self.v, self.unit, self.name)


@dataclass
class Waveform:
    """Full-rate samples of one batch channel over a window: ``t[k] = stamp + k*dt``."""

    t: np.ndarray
    v: np.ndarray
    dt_s: float
    unit: str = ""
    name: str = ""
    gaps: int = 0  # batches whose first sample did not follow the previous batch's last


@dataclass
class BagSignals:
    """Section 4.2 signals of one bag (each a :class:`Series` on the bag's time axis)."""

    path: str
    t0_ns: int
    vehicle_speed: Series
    motor_speed: Series
    acceleration: Series
    half_shaft_torque: Series
    motor_torque: Series
    speed_reference: Series | None = None
    load_reference: Series | None = None
    omega_e: Series | None = None
    r_tyre: float = R_TYRE_M
    counts: dict[str, int] = field(default_factory=dict)
    health: object = None  # BagHealth of a recovered bag, else None

    def get(self, name: str) -> Series:
        s = getattr(self, name, None)
        if not isinstance(s, Series):
            raise BagError(f"{self.path}: no signal {name!r}")
        return s

    @property
    def span_s(self) -> tuple[float, float]:
        t = self.motor_speed.t
        return (float(t[0]), float(t[-1])) if t.size else (0.0, 0.0)


class _Growable:
    """A float64/int64 column that grows by chunks (no Python list of floats)."""

    def __init__(self, dtype: str = "f8", chunk: int = 65536) -> None:
        self.dtype = dtype
        self.chunk = chunk
        self.parts: list[np.ndarray] = []
        self.buf = np.empty(chunk, dtype=dtype)
        self.n = 0

    def extend(self, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=self.dtype).reshape(-1)
        i = 0
        while i < values.size:
            k = min(values.size - i, self.buf.size - self.n)
            self.buf[self.n:self.n + k] = values[i:i + k]
            self.n += k
            i += k
            if self.n == self.buf.size:
                self.parts.append(self.buf)
                self.buf = np.empty(self.chunk, dtype=self.dtype)
                self.n = 0

    def array(self) -> np.ndarray:
        return np.concatenate([*self.parts, self.buf[:self.n]])


# --- block decoding -----------------------------------------------------------------------------

# a column: (output name, field, selector) with field "position"|"velocity"|"effort"|"vector"|
# "force"|"torque" and selector a joint name (JointState) or an index
Column = tuple[str, str, str | int]


class _TopicExtractor:
    """Buffers CDR bytes of one topic and decodes them block-wise into columns."""

    def __init__(self, topic: str, columns: list[Column], typestore: object) -> None:
        self.topic = topic
        self.columns = columns
        self.typestore = typestore
        self.pending: list[bytes] = []
        self.msgtype = ""
        self.stamps = _Growable("i8")
        self.out = {name: _Growable() for name, _, _ in columns}
        self.layout: T.FixedLayout | None = None
        self.fast_index: dict[str, tuple[str, int]] = {}
        self.probed = False
        self.count = 0

    def add(self, msgtype: str, data: bytes | memoryview) -> None:
        self.msgtype = msgtype
        self.pending.append(bytes(data))
        if len(self.pending) >= BLOCK:
            self.flush()

    def add_block(self, block: RawBlock) -> None:
        """A block from :meth:`BagReader.blocks` (rows decoded without a Python loop)."""
        self.flush()
        self.msgtype = block.msgtype
        if block.rows is not None:
            self._decode(block.rows, None)
        else:
            self._decode(None, block.datas or [])

    def _select(self, msg: object, fname: str, sel: str | int) -> float:
        if fname in ("position", "velocity", "effort"):
            arr = getattr(msg, fname)
            if isinstance(sel, str):
                names = list(msg.name)
                if sel not in names:
                    raise BagError(
                        f"{self.topic}: joint {sel!r} missing (names: {', '.join(names)})"
                    )
                idx = names.index(sel)
            else:
                idx = sel
            if idx >= len(arr):
                raise BagError(f"{self.topic}: {fname} has {len(arr)} values, need index {idx}")
            return float(arr[idx])
        if fname == "vector":
            return float(getattr(msg.vector, "xyz"[sel]))
        if fname in ("force", "torque"):
            return float(getattr(getattr(msg.wrench, fname), "xyz"[sel]))
        raise BagError(f"unknown field {fname}")

    def _setup_fast(self, first: object) -> None:
        self.layout = T.layout_of(first)
        self.fast_index = {}
        if self.layout is None:
            return
        for name, fname, sel in self.columns:
            key = fname
            if key not in self.layout.fields:
                self.layout = None
                return
            if isinstance(sel, str):
                names = list(getattr(first, "name", []))
                if sel not in names:
                    self.layout = None  # the slow path raises the clear error
                    return
                idx = names.index(sel)
            else:
                idx = sel
            if idx >= self.layout.fields[key][1]:
                self.layout = None
                return
            self.fast_index[name] = (key, idx)

    def flush(self) -> None:
        if self.pending:
            block, self.pending = self.pending, []
            self._decode(None, block)

    def _decode(self, rows: np.ndarray | None, datas: list[bytes] | None) -> None:
        n = rows.shape[0] if rows is not None else len(datas or [])
        if n == 0:
            return
        self.count += n
        if not self.probed:  # the first message decides whether a fixed layout applies
            self.probed = True
            first = rows[0].tobytes() if rows is not None else datas[0]
            self._setup_fast(T.decode_cdr(first, self.msgtype, self.typestore))
        lay = self.layout
        if lay is not None:
            fixed = rows
            if fixed is None:
                size = lay.size
                if all(len(b) == size for b in datas):
                    fixed = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(n, size)
                elif all(len(b) >= size for b in datas):  # trailing bytes (rclpy): ignore them
                    fixed = np.frombuffer(
                        b"".join(b[:size] for b in datas), dtype=np.uint8
                    ).reshape(n, size)
            elif fixed.shape[1] > lay.size:
                fixed = fixed[:, :lay.size]
            if (fixed is not None and fixed.shape[1] == lay.size
                    and bool(lay.matches_rows(fixed).all())):
                self.stamps.extend(lay.decode(fixed, "stamp_ns"))
                for name, (key, idx) in self.fast_index.items():
                    self.out[name].extend(lay.decode(fixed, key)[:, idx])
                return
        # slow path: one message at a time
        if datas is None:
            datas = [r.tobytes() for r in rows]
        st = np.empty(n, dtype=np.int64)
        cols = {name: np.empty(n) for name, _, _ in self.columns}
        for i, data in enumerate(datas):
            msg = T.decode_cdr(data, self.msgtype, self.typestore)
            st[i] = T.stamp_ns(msg)
            for name, fname, sel in self.columns:
                cols[name][i] = self._select(msg, fname, sel)
        self.stamps.extend(st)
        for name in cols:
            self.out[name].extend(cols[name])

    def result(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        self.flush()
        st = self.stamps.array()
        cols = {k: g.array() for k, g in self.out.items()}
        if st.size > 1 and np.any(np.diff(st) < 0):  # header stamps out of order: sort
            order = np.argsort(st, kind="stable")
            st = st[order]
            cols = {k: v[order] for k, v in cols.items()}
        return st, cols


def time_origin_ns(first_stamp_ns: int) -> int:
    """0 for sim time (first stamp below 1000 s), else the first stamp itself."""
    return 0 if first_stamp_ns < SIM_TIME_LIMIT_NS else int(first_stamp_ns)


def savgol_derivative(y: np.ndarray, dt: float, n: int) -> np.ndarray:
    """First derivative by a Savitzky-Golay quadratic fit over ``n`` (odd) samples.

    Interior: the quadratic's slope at the centre equals the least-squares line's, so the kernel
    is ``j / sum(j^2) / dt`` for j = -m..m. The first and last m samples use the quadratic fitted
    to the first/last n samples, differentiated where they are (scipy's ``mode="interp"``).
    """
    y = np.asarray(y, dtype=float)
    if n % 2 == 0 or n < 3:
        raise BagError(f"Savitzky-Golay window must be odd and >= 3, got {n}")
    if y.size < n:
        return np.gradient(y, dt) if y.size > 1 else np.zeros_like(y)
    m = n // 2
    j = np.arange(-m, m + 1, dtype=float)
    kernel = j / (np.dot(j, j) * dt)
    out = np.empty_like(y)
    out[m:-m] = np.correlate(y, kernel, mode="valid")
    x = np.arange(n, dtype=float)
    for seg, idx in ((y[:n], np.arange(m)), (y[-n:], np.arange(n - m, n))):
        c2, c1, _ = np.polyfit(x, seg, 2)
        d = (2 * c2 * idx + c1) / dt
        if idx[0] == 0:
            out[:m] = d
        else:
            out[-m:] = d
    return out


def vehicle_acceleration(t: np.ndarray, v_ms: np.ndarray, window_s: float = 0.02) -> np.ndarray:
    """dv/dt [m/s^2] by a Savitzky-Golay quadratic fit over ``window_s`` (module docstring)."""
    if t.size < 5:
        return np.gradient(v_ms, t) if t.size > 1 else np.zeros_like(v_ms)
    dts = np.diff(t)
    dt = float(np.median(dts))
    if dt <= 0:
        raise BagError("joint_states stamps do not advance: cannot differentiate the speed")
    n = max(5, int(round(window_s / dt)) | 1)
    if np.all(np.abs(dts - dt) <= 0.01 * dt):
        return savgol_derivative(v_ms, dt, n)
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    ag = savgol_derivative(np.interp(grid, t, v_ms), dt, n)
    return np.interp(t, grid, ag)


def read_topics(
    reader: BagReader,
    specs: dict[str, list[Column]],
    start_ns: int | None = None,
    stop_ns: int | None = None,
) -> dict[str, tuple[np.ndarray, dict[str, np.ndarray]]]:
    """Columns of several topics in one streaming pass: ``{topic: (stamps_ns, {name:
    values})}`` for each topic of ``specs`` the bag has (with messages).

    Signals are addressed the v1 way, one topic per signal group (``(name, field,
    selector)``: ``("w", "velocity", "motor")`` of joint_states, ``("tref", "torque", 2)`` of
    motor_torque...). In a v2 bag the v1 per-period topics are absent; their signals are read
    from ``/ieds/state`` and ``/ieds/command`` (:func:`ieds_common.contract.v1_signal_in_v2`)
    and returned under the v1 topic's name, so every reader takes both contracts.
    """
    plan: dict[str, list[Column]] = {}
    alias: dict[str, tuple[str, list[tuple[str, str]]]] = {}
    for topic, cols in specs.items():
        src = reader.source_of(topic)
        if not reader.has(src):
            continue
        if src == topic:
            plan.setdefault(topic, []).extend(cols)
            continue
        pairs = []
        for name, fname, sel in cols:
            try:
                _, f2, n2 = v1_signal_in_v2(topic, fname, sel)
            except ContractError as exc:
                raise BagError(f"bag {reader.path}: {exc}") from None
            key = f"{topic}|{name}"              # the v1 topics share one v2 message
            plan.setdefault(src, []).append((key, f2, n2))
            pairs.append((name, key))
        alias[topic] = (src, pairs)
    ex = {t: _TopicExtractor(t, c, reader.typestore) for t, c in plan.items()}
    if ex:
        for blk in reader.blocks(list(ex), start_ns=start_ns, stop_ns=stop_ns):
            ex[blk.topic].add_block(blk)
    got = {t: e.result() for t, e in ex.items()}
    out = {t: got[t] for t in specs if t in got and t not in alias}
    for topic, (src, pairs) in alias.items():
        st, cols = got[src]
        out[topic] = (st, {name: cols[key] for name, key in pairs})
    return out


def extract_signals(
    bag: str | os.PathLike[str] | BagReader,
    *,
    r_tyre: float = R_TYRE_M,
    accel_window_s: float = 0.02,
    recover: bool = False,
) -> BagSignals:
    """Section 4.2 signals of a bag (path or open :class:`BagReader`), one streaming pass over
    joint_states, speed_reference and harmonic_current. Raises
    :class:`~ieds_bench_bridge.errors.MissingTopicError` if joint_states is absent."""
    if not r_tyre > 0:
        raise BagError(f"tyre radius must be > 0 m, got {r_tyre}")
    own = not isinstance(bag, BagReader)
    reader = BagReader(bag, recover=recover) if own else bag
    try:
        reader.require([T.JOINT_STATES])
        data = read_topics(
            reader,
            {
                T.JOINT_STATES: [
                    ("w_motor", "velocity", "motor"),
                    ("w_vehicle", "velocity", "vehicle"),
                    ("t_wheel", "effort", "wheel"),
                    ("t_motor", "effort", "motor"),
                ],
                T.SPEED_REFERENCE: [("ref", "vector", 0), ("load", "vector", 1)],
                T.HARMONIC_CURRENT: [("omega_e", "velocity", 0)],
            },
        )
    finally:
        if own:
            reader.close()
    st, js = data[T.JOINT_STATES]
    if st.size == 0:
        raise BagError(f"bag {reader.path}: {T.JOINT_STATES} has no message")
    t0 = time_origin_ns(int(st[0]))
    t = (st - t0) / 1e9
    v_ms = js["w_vehicle"] * r_tyre
    acc = vehicle_acceleration(t, v_ms, accel_window_s)
    sig = BagSignals(
        path=str(reader.path),
        t0_ns=t0,
        vehicle_speed=Series(t, v_ms * 3.6, "km/h", "vehicle_speed"),
        motor_speed=Series(t, js["w_motor"] * RPM_PER_RAD_S, "rpm", "motor_speed"),
        acceleration=Series(t, acc, "m/s^2", "acceleration"),
        half_shaft_torque=Series(t, js["t_wheel"], "N*m", "half_shaft_torque"),
        motor_torque=Series(t, js["t_motor"], "N*m", "motor_torque"),
        r_tyre=r_tyre,
        counts={k: int(v[0].size) for k, v in data.items()},
        health=reader.health,
    )
    if T.SPEED_REFERENCE in data:
        rs, rc = data[T.SPEED_REFERENCE]
        tr = (rs - t0) / 1e9
        sig.speed_reference = Series(tr, rc["ref"], "rad/s", "speed_reference")
        sig.load_reference = Series(tr, rc["load"], "N*m", "load_reference")
    if T.HARMONIC_CURRENT in data:
        hs, hc = data[T.HARMONIC_CURRENT]
        sig.omega_e = Series((hs - t0) / 1e9, hc["omega_e"], "rad/s", "omega_e")
    return sig


def _batch_groups(
    block: RawBlock, typestore: object
) -> list[tuple[np.ndarray, np.ndarray, list[str], dict[str, np.ndarray]]]:
    """A block of batch messages as groups of equal length: ``[(stamps_ns, dt_ns per message,
    names, {"position"|"velocity"|"effort": (n, N)})]`` (a v2 batch carries N periods, and the
    last one of a run, or one after a missing period, fewer)."""
    rows = block.rows
    if rows is not None:
        first = T.decode_cdr(rows[0].tobytes(), block.msgtype, typestore)
        lay = T.layout_of(first)
        if lay is not None and rows.shape[1] >= lay.size:
            fixed = rows[:, :lay.size]
            if bool(lay.matches_rows(fixed).all()):
                n = fixed.shape[0]
                dt = np.full(n, T.parse_batch_dt_ns(first.header.frame_id), dtype=np.int64)
                arrs = {f: lay.decode(fixed, f) for f in ("position", "velocity", "effort")}
                return [(lay.decode(fixed, "stamp_ns"), dt, list(first.name), arrs)]
    msgs = [T.decode_cdr(d, block.msgtype, typestore) for d in block.as_bytes()]
    names = {tuple(m.name) for m in msgs}
    if len(names) != 1:
        raise BagError(f"{block.topic}: batch channel names change: {sorted(names)}")
    groups: dict[int, list[object]] = {}
    for m in msgs:
        n_pos, n_vel, n_eff = len(m.position), len(m.velocity), len(m.effort)
        if not n_pos == n_vel == n_eff:
            raise BagError(f"{block.topic}: batch channels differ in length: {n_pos}, "
                           f"{n_vel}, {n_eff}")
        groups.setdefault(n_pos, []).append(m)
    out = []
    for group in groups.values():
        st = np.array([T.stamp_ns(m) for m in group], dtype=np.int64)
        dt = np.array([T.parse_batch_dt_ns(m.header.frame_id) for m in group], dtype=np.int64)
        arrs = {f: np.array([np.asarray(getattr(m, f), dtype=float) for m in group]
                            ).reshape(len(group), -1) for f in ("position", "velocity", "effort")}
        out.append((st, dt, list(msgs[0].name), arrs))
    return out


def extract_waveforms(
    bag: str | os.PathLike[str] | BagReader,
    topic: str,
    t0_s: float,
    t1_s: float,
    *,
    t0_ns: int = 0,
    channels: Iterable[str] | None = None,
    margin_s: float = 1.0,
    recover: bool = False,
) -> dict[str, Waveform]:
    """Full-rate samples of a batch topic with ``t0_s <= t <= t1_s`` (bag axis, origin
    ``t0_ns``). ``channels``: names of the batch (default all, e.g. ``i_a, i_b, i_c``). Reads only
    the part of the bag around the window (log time +- ``margin_s``), so the memory is that of the
    window, whatever the bag's length. Batches of any length (v1: one period each; v2: N
    periods, shorter at the end of a run)."""
    own = not isinstance(bag, BagReader)
    reader = BagReader(bag, recover=recover) if own else bag
    lo_ns = t0_ns + int(round(t0_s * 1e9))
    hi_ns = t0_ns + int(round(t1_s * 1e9))
    fields = ("position", "velocity", "effort")
    times: list[np.ndarray] = []
    values: dict[str, list[np.ndarray]] = {f: [] for f in fields}
    starts: list[np.ndarray] = []
    ends: list[np.ndarray] = []
    dts: list[np.ndarray] = []
    names: list[str] | None = None
    try:
        reader.require([topic])
        lo = t0_ns + int((t0_s - margin_s) * 1e9)
        hi = t0_ns + int((t1_s + margin_s) * 1e9)
        for blk in reader.blocks([topic], start_ns=max(0, lo), stop_ns=hi):
            for st, dt, nm, arrs in _batch_groups(blk, reader.typestore):
                if names is None:
                    names = nm
                elif nm != names:
                    raise BagError(f"{topic}: batch channel names change: {names} vs {nm}")
                nsamp = arrs["position"].shape[1]
                keep = (st + nsamp * dt >= lo_ns) & (st <= hi_ns)
                if not keep.any():
                    continue
                st, dt = st[keep], dt[keep]
                times.append((st[:, None] + dt[:, None] * np.arange(nsamp)[None, :]).reshape(-1))
                for f in fields:
                    values[f].append(arrs[f][keep].reshape(-1))
                starts.append(st)
                ends.append(st + nsamp * dt)
                dts.append(dt)
    finally:
        if own:
            reader.close()
    if not times or names is None:
        raise BagError(
            f"bag {reader.path}: no {topic} batch in {t0_s:.6g}..{t1_s:.6g} s "
            f"(bag spans {reader.duration_s:.6g} s)"
        )
    dt_all = np.concatenate(dts)
    if np.any(dt_all != dt_all[0]):
        raise BagError(f"{topic}: sample period changes within the window "
                       f"({np.unique(dt_all)} ns)")
    dtn = int(dt_all[0])
    t_ns = np.concatenate(times)
    order = np.argsort(t_ns, kind="stable") if np.any(np.diff(t_ns) < 0) else None
    st_all, end_all = np.concatenate(starts), np.concatenate(ends)
    if np.any(np.diff(st_all) < 0):
        o = np.argsort(st_all, kind="stable")
        st_all, end_all = st_all[o], end_all[o]
    # batches whose first sample does not follow the previous batch's last one
    gaps = int(np.count_nonzero(np.abs(st_all[1:] - end_all[:-1]) > dtn // 2))
    t_all = (t_ns - t0_ns) / 1e9
    if order is not None:
        t_all = t_all[order]
    keep = (t_all >= t0_s) & (t_all <= t1_s)
    wanted = names if channels is None else list(channels)
    out: dict[str, Waveform] = {}
    for ch in wanted:
        if ch not in names:
            raise BagError(f"{topic}: channel {ch!r} missing (names: {', '.join(names)})")
        k = names.index(ch)
        if k > 2:
            raise BagError(f"{topic}: channel {ch!r} beyond position/velocity/effort")
        v = np.concatenate(values[fields[k]])
        if order is not None:
            v = v[order]
        out[ch] = Waveform(t_all[keep], v[keep], dtn / 1e9, "", ch, gaps)
    return out
