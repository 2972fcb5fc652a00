"""Checksum algorithms of a bench mapping against published test vectors.

Independent oracles: the CRC catalogue's check values (the CRC over the ASCII bytes
``123456789``: CRC-8/SAE-J1850 0x4B, CRC-8/AUTOSAR 0xDF, CRC-8/SMBUS 0xF4, CRC-8/CDMA2000 0xDA,
CRC-8/I-432-1 0xA1, CRC-8/GSM-A 0x37), the AUTOSAR E2E profile 1 examples (data id 0x123, eight
zero bytes with the CRC in byte 0 and the counter in the low nibble of byte 1: counter 0 and 1
give 0xCC / 0x91 in mode both, 0xCE / 0x02 in mode alt, 0xCE / 0x93 in mode low), and the
XOR / sum by hand. The compiled engine computes the same bytes (its plan from the same
definitions).
"""
from __future__ import annotations

import pytest

from ieds_bench_bridge.can import native
from ieds_bench_bridge.can.protection import ALGORITHMS, checksum_from_mapping, crc8
from ieds_bench_bridge.errors import DbcError

CHECK = b"123456789"


@pytest.mark.parametrize("spec, check", [
    ({"algorithm": "crc8_sae_j1850"}, 0x4B),
    ({"algorithm": "crc8_autosar"}, 0xDF),
    ({"algorithm": "crc8", "poly": 0x07, "init": 0x00}, 0xF4),                 # SMBUS
    ({"algorithm": "crc8", "poly": 0x9B, "init": 0xFF}, 0xDA),                 # CDMA2000
    ({"algorithm": "crc8", "poly": 0x07, "init": 0x00, "xorout": 0x55}, 0xA1),  # I-432-1
    ({"algorithm": "crc8", "poly": 0x1D, "init": 0x00}, 0x37),                 # GSM-A
    # by hand: 0x31 ^ 0x32 ^ ... ^ 0x39 = 0x31; 0x31 + ... + 0x39 = 477 = 0x1DD -> 0xFF - 0xDD
    ({"algorithm": "xor8"}, 0x31),
    ({"algorithm": "sum_complement8"}, 0x22),
])
def test_catalogue_check_values(spec, check) -> None:
    chk = checksum_from_mapping(spec, frame_id=0, where="t")
    assert chk.compute(CHECK) == check
    assert chk.compute(bytearray(CHECK), counter=3) == check      # no prefix: parity is moot


@pytest.mark.parametrize("mode, crc0, crc1", [("both", 0xCC, 0x91), ("alt", 0xCE, 0x02),
                                              ("low", 0xCE, 0x93)])
def test_autosar_e2e_profile1_examples(mode, crc0, crc1) -> None:
    chk = checksum_from_mapping({"algorithm": "e2e_p01", "data_id": 0x123,
                                 "data_id_mode": mode}, frame_id=0, where="t")
    frame = bytearray(8)                       # CRC byte 0, counter in byte 1's low nibble
    assert chk.compute(frame[1:], counter=0) == crc0
    frame[1] = 1
    assert chk.compute(frame[1:], counter=1) == crc1


def test_frame_id_prefixes() -> None:
    data = bytes(range(7))
    fid = 0x18FF0120
    le32 = checksum_from_mapping({"algorithm": "crc8_sae_j1850", "prefix": "frame_id_le32"},
                                 frame_id=fid, where="t")
    assert le32.compute(data) == crc8(fid.to_bytes(4, "little") + data, 0x1D, 0xFF, 0xFF)
    listed = checksum_from_mapping({"algorithm": "xor8", "prefix": [0x12, 0x34]}, frame_id=0,
                                   where="t")
    assert listed.compute(b"\x00") == 0x12 ^ 0x34
    with pytest.raises(DbcError, match="frame id 0x18FF0120 needs 4 bytes"):
        checksum_from_mapping({"algorithm": "crc8_sae_j1850", "prefix": "frame_id_le16"},
                              frame_id=fid, where="t")


@pytest.mark.parametrize("spec, pattern", [
    ({"algorithm": "crc16"}, r"t.algorithm = 'crc16': unknown checksum algorithm \(documented: "
                             + ", ".join(ALGORITHMS)),
    ({"algorithm": "crc8", "poly": 0x07}, "algorithm crc8 needs init"),
    ({"algorithm": "crc8_autosar", "poly": 0x07}, "only for algorithm crc8"),
    ({"algorithm": "e2e_p01"}, "e2e_p01 needs a 16-bit data id"),
    ({"algorithm": "e2e_p01", "data_id": 1, "data_id_mode": "nibble"}, "nibble mode"),
    ({"algorithm": "xor8", "data_id": 5}, "only for algorithm e2e_p01"),
    ({"algorithm": "xor8", "width": 4}, r"t.width: unknown key"),
])
def test_bad_checksum_definitions_refused(spec, pattern) -> None:
    with pytest.raises(DbcError, match=pattern):
        checksum_from_mapping(spec, frame_id=0, where="t")


def test_engine_computes_the_same_checksums() -> None:
    """One 8-byte message per algorithm, checksum in byte 0 (as E2E profile 1 puts it): the
    engine's checksum over random payloads and both counter parities is the Python one."""
    import random

    specs = [{"algorithm": a} for a in ("crc8_sae_j1850", "crc8_autosar", "xor8",
                                        "sum_complement8")]
    specs += [{"algorithm": "crc8", "poly": 0x07, "init": 0x00, "xorout": 0x55},
              {"algorithm": "e2e_p01", "data_id": 0x0B20, "data_id_mode": "alt"},
              {"algorithm": "crc8_sae_j1850", "prefix": "frame_id_le16"}]
    plans, chks = [], []
    for k, spec in enumerate(specs):
        chk = checksum_from_mapping(spec, frame_id=0x100 + k, where="t")
        chks.append(chk)
        signals = [{"name": "chk", "shift": 0, "length": 8},
                   {"name": "ctr", "shift": 8, "length": 4},
                   {"name": "rest", "shift": 16, "length": 48}]
        plans.append({"name": f"m{k}", "id": 0x100 + k, "length": 8, "signals": signals,
                      "counter": 1, "counter_modulo": 16, "checksum": 0, "checksum_byte": 0,
                      **chk.engine_plan()})
    codec = native.engine().Codec(plans)
    rng = random.Random(5)
    for _ in range(500):
        k = rng.randrange(len(specs))
        data = bytes(rng.randrange(256) for _ in range(8))
        counter = rng.randrange(16)
        assert codec.checksum(k, data, counter) == chks[k].compute(data[1:], counter), specs[k]
