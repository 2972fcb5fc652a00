"""Bags cut off mid-write: detected, partially recovered, and the loss counted correctly.

The expected numbers come from the complete bag through the mcap library's own index (chunk
indexes and message indexes: where every message record ends in the file), independent of the
recovery scanner."""
from __future__ import annotations

import io
import json
import shutil
import warnings

import numpy as np
import pytest
import yaml
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import MessageIndex
from mcap.writer import CompressionType
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2McapWriter
from rosbags.highlevel import AnyReader

from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader
from ieds_tools.bags.recover import inspect_bag, repair_bag
from ieds_tools.bags.writer import BagWriter
from ieds_tools.cli import main as cli_main
from ieds_tools.errors import BagTruncatedError, NotABagError

N = 2500  # ~2.4 MiB: three chunks


@pytest.fixture(scope="module")
def complete(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "full"
    rng = np.random.default_rng(11)
    with BagWriter(path, [T.JOINT_STATES, T.CURRENT_ABC_BATCH, T.SPEED_REFERENCE]) as w:
        for k in range(N):
            st = 1_000_000 * k
            w.write(T.JOINT_STATES, st, T.joint_state_msg(st, T.JOINT_NAMES, rng.normal(size=7)))
            w.write(T.CURRENT_ABC_BATCH, st, T.batch_msg(
                st, 50_000, T.ABC_BATCH_NAMES, rng.normal(size=20), np.zeros(20), np.zeros(20)))
            w.write(T.SPEED_REFERENCE, st, T.vector3_stamped(st, float(k)))
    return path


def _message_ends(mcap_path):
    """[(end offset of the message record in the file, log time, topic)] via mcap's index."""
    data = mcap_path.read_bytes()
    with mcap_path.open("rb") as f:
        summary = make_reader(f).get_summary()
    out = []
    for ci in summary.chunk_indexes:
        assert ci.compression == ""
        records_start = ci.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(ci.compression) + 8
        for cid, off in ci.message_index_offsets.items():
            stream = ReadDataStream(io.BytesIO(data[off + 9:off + 9 + 2 + 4 + 10**7]))
            idx = MessageIndex.read(stream)
            for log_time, rec_off in idx.records:
                start = records_start + rec_off
                length = int.from_bytes(data[start + 1:start + 9], "little")
                out.append((start + 9 + length, log_time, summary.channels[cid].topic))
    return sorted(out)


def _cut_copy(src, dst, offset, keep_metadata=True):
    shutil.copytree(src, dst)
    f = dst / f"{src.name}.mcap"
    with f.open("r+b") as fh:
        fh.truncate(offset)
    if not keep_metadata:
        (dst / "metadata.yaml").unlink()
    return f


FRACTIONS = [0.0, 0.00001, 0.2, 0.41, 0.5, 0.77, 0.93, 0.9995]


@pytest.mark.parametrize("frac", FRACTIONS)
def test_cut_bag_is_detected_and_the_loss_counted_exactly(complete, tmp_path, frac):
    mcap = complete / "full.mcap"
    size = mcap.stat().st_size
    ends = _message_ends(mcap)
    total = len(ends)
    assert total == 3 * N
    offset = int(size * frac)
    cut = tmp_path / "cut"
    _cut_copy(complete, cut, offset)
    readable = [e for e in ends if e[0] <= offset]
    h = inspect_bag(cut)
    assert not h.complete and h.has_metadata
    assert h.messages_readable == len(readable)
    assert h.messages_expected == total
    assert h.messages_lost == total - len(readable)
    lost_by_topic = {}
    for _, _, topic in ends[len(readable):]:
        lost_by_topic[topic] = lost_by_topic.get(topic, 0) + 1
    assert h.lost_by_topic == lost_by_topic
    if readable:
        last = max(e[1] for e in readable)
        assert h.last_stamp_ns == last
        assert h.seconds_lost == pytest.approx((ends[-1][1] - last) / 1e9)
    assert h.bytes_total == offset
    assert "INCOMPLETE" in h.describe() and f"{h.messages_lost} of {total}" in h.describe()
    with pytest.raises(BagTruncatedError, match="INCOMPLETE") as ei:
        BagReader(cut)
    assert ei.value.health.messages_lost == h.messages_lost
    if offset < 8:
        return
    with pytest.warns(UserWarning, match="INCOMPLETE"):
        r = BagReader(cut, recover=True)
    with r:
        got = [(m.log_ns, m.topic) for m in r.messages()]
    assert sorted(got) == sorted((e[1], e[2]) for e in readable)
    # without metadata.yaml (a killed recorder) the readable count is the same; the exact loss
    # is unknowable (only the cut record's size is), so messages_lost is None
    cut2 = tmp_path / "cut2"
    _cut_copy(complete, cut2, offset, keep_metadata=False)
    h2 = inspect_bag(cut2)
    assert h2.messages_readable == len(readable) and h2.messages_lost is None
    assert "metadata.yaml missing" in h2.reason and "No metadata.yaml" in h2.describe()
    if readable and not h2.data_complete:
        assert h2.messages_lost_estimate is not None
        # a lower bound on the lost time is known only when the cut falls inside a chunk; when
        # it is, it bounds the true loss (known here from the complete bag) from below
        if h2.seconds_lost_min is not None:
            true_lost_s = (ends[-1][1] - max(e[1] for e in readable)) / 1e9
            assert 0.0 <= h2.seconds_lost_min <= true_lost_s + 1e-9


def test_cut_in_the_summary_loses_no_message(complete, tmp_path):
    mcap = complete / "full.mcap"
    ends = _message_ends(mcap)
    offset = ends[-1][0] + 200  # past the last chunk's message indexes, inside the summary
    cut = tmp_path / "cut"
    _cut_copy(complete, cut, min(offset, mcap.stat().st_size - 10))
    h = inspect_bag(cut)
    assert not h.complete and h.messages_lost == 0 and h.messages_readable == 3 * N


def test_repair_writes_a_complete_bag_that_other_readers_read(complete, tmp_path):
    offset = int((complete / "full.mcap").stat().st_size * 0.6)
    cut = tmp_path / "cut"
    _cut_copy(complete, cut, offset, keep_metadata=False)
    ends = _message_ends(complete / "full.mcap")
    n_ok = sum(1 for e in ends if e[0] <= offset)
    out = tmp_path / "repaired"
    h = repair_bag(cut, out)
    assert h.messages_readable == n_ok
    assert inspect_bag(out).complete
    with AnyReader([out]) as r:
        assert r.message_count == n_ok
        qos = {c.topic: c.ext.offered_qos_profiles for c in r.connections}
    assert qos[T.JOINT_STATES][0].depth == T.CONTRACT_TOPICS_V1[T.JOINT_STATES].qos.depth
    with (out / "repaired.mcap").open("rb") as f:
        n = sum(1 for _ in make_reader(f, decoder_factories=[DecoderFactory()])
                .iter_decoded_messages())
    assert n == n_ok
    with BagReader(out) as r:
        assert r.recovered and r.complete
        assert json.loads(r.custom_data["ieds.health"])["messages_readable"] == n_ok


def test_zstd_mcap_cut_mid_chunk_recovers_the_streamable_part(tmp_path):
    path = tmp_path / "z.mcap"
    js_def = T.TYPESTORE.generate_msgdef(T.VECTOR3_STAMPED, ros_version=2)[0]
    with path.open("wb") as f:
        w = Ros2McapWriter(f, chunk_size=4096, compression=CompressionType.ZSTD)
        s = w.register_msgdef(T.VECTOR3_STAMPED, js_def)
        for k in range(2000):
            w.write_message(T.CURRENT_ABC, s, {
                "header": {"stamp": {"sec": 0, "nanosec": k}, "frame_id": ""},
                "vector": {"x": float(k), "y": 0.0, "z": 0.0}}, log_time=k)
        w.finish()
    data = path.read_bytes()
    cut = tmp_path / "zcut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    h = inspect_bag(cut)
    assert not h.complete and 0 < h.messages_readable < 2000
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        with BagReader(cut, recover=True) as r:
            xs = [m.decode().vector.x for m in r.messages()]
    assert xs == [float(k) for k in range(len(xs))] and len(xs) == h.messages_readable


def test_bag_info_reports_status_and_repairs(complete, tmp_path, capsys):
    assert cli_main(["bag-info", str(complete)]) == 0
    out = capsys.readouterr().out
    assert "status:    complete" in out and T.JOINT_STATES in out and str(N) in out
    assert "contract:  v1" in out                          # no ieds.contract: an older bag
    cut = tmp_path / "cut"
    _cut_copy(complete, cut, int((complete / "full.mcap").stat().st_size * 0.5))
    rep = tmp_path / "rep"
    assert cli_main(["bag-info", str(cut), "--repair", str(rep)]) == 3
    out = capsys.readouterr().out
    assert "TRUNCATED" in out and "Lost:" in out
    assert cli_main(["bag-info", str(rep), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["complete"] and info["recovered_copy"] and info["contract"] == 1
    assert info["recovered_from"] == str(cut.resolve())
    meta = yaml.safe_load((rep / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["message_count"] == info["messages"]


def _random_bytes(path, n=4096, seed=3):
    path.write_bytes(np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes())
    return path


@pytest.mark.parametrize("where", ["file", "directory", "no-suffix", "db3"])
def test_bag_info_on_random_bytes_says_not_a_bag_and_repairs_nothing(tmp_path, capsys, where):
    if where == "directory":                  # a "bag" directory whose only MCAP is noise
        bag = tmp_path / "noise"
        bag.mkdir()
        _random_bytes(bag / "noise_0.mcap")
    else:
        name = {"file": "noise.mcap", "no-suffix": "noise", "db3": "noise.db3"}[where]
        bag = _random_bytes(tmp_path / name)
    want = {"db3": "is not an SQLite database", "no-suffix": "is not a bag"}.get(
        where, "is not an MCAP file")
    rep = tmp_path / "rep"
    for argv in (["bag-info", str(bag)], ["bag-info", str(bag), "--json"],
                 ["bag-info", str(bag), "--repair", str(rep)]):
        assert cli_main(argv) == 1, argv
        out, err = capsys.readouterr()
        assert want in err and "TRUNCATED" not in out + err and "Lost" not in out + err, err
        assert not rep.exists()                               # --repair wrote nothing
    with pytest.raises(NotABagError, match=want):
        repair_bag(bag, rep)
    assert not rep.exists()
    with pytest.raises(NotABagError, match=want):
        BagReader(bag, recover=True)


def test_a_bag_cut_short_is_not_taken_for_noise(complete, tmp_path):
    # cut inside the magic or before it: an MCAP cut short (empty, or a prefix of the magic)
    for offset in (0, 3):
        cut = tmp_path / f"cut{offset}"
        _cut_copy(complete, cut, offset)
        h = inspect_bag(cut)
        assert not h.complete and h.messages_readable == 0, h.reason


def test_command_line_errors_name_the_options_not_the_python_api(complete, tmp_path, capsys):
    cut = tmp_path / "cut"
    _cut_copy(complete, cut, int((complete / "full.mcap").stat().st_size * 0.5))
    with pytest.raises(BagTruncatedError, match=r"recover=True"):      # the library: its API
        BagReader(cut)
    # a command with --recover names it; every command names bag-info --repair
    assert cli_main(["replay", str(cut), "--rerun-controller"]) == 1
    err = capsys.readouterr().err
    assert "INCOMPLETE" in err and "Use --recover" in err, err
    assert f"`ieds bag-info {cut} --repair OUT`" in err and "recover=True" not in err
    assert cli_main(["compare", str(cut), str(complete)]) == 1
    err = capsys.readouterr().err
    assert "--recover" in err and "recover=True" not in err, err
