"""RDT codec, status decoding, sequence tracking and calibration parsing (no sockets)."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dpaftg_ctrl.drivers.ati.calibration import (
    Calibration,
    CalibrationError,
    load_calibration,
    parse_calibration_xml,
)
from dpaftg_ctrl.drivers.ati.emulator import calibration_xml
from dpaftg_ctrl.drivers.ati.rdt import (
    RECORD_SIZE,
    RdtCommand,
    RdtDecodeError,
    SequenceTracker,
    StatusBit,
    decode_records,
    decode_request,
    decode_status,
    encode_record,
    encode_request,
)

INT32 = st.integers(-(1 << 31), (1 << 31) - 1)
UINT32 = st.integers(0, (1 << 32) - 1)


def test_request_bytes_are_the_documented_layout():
    assert encode_request(RdtCommand.START_REALTIME, 0) == bytes.fromhex("1234 0002 00000000")
    assert encode_request(RdtCommand.SET_SOFTWARE_BIAS, 7) == bytes.fromhex("1234 0042 00000007")
    req = decode_request(bytes.fromhex("1234 0003 0000000a"))
    assert (req.command, req.sample_count) == (RdtCommand.START_BUFFERED, 10)


def test_request_with_wrong_header_or_size_is_refused():
    with pytest.raises(RdtDecodeError, match="header"):
        decode_request(bytes.fromhex("4321 0002 00000000"))
    with pytest.raises(RdtDecodeError, match="8 bytes"):
        decode_request(bytes.fromhex("1234 0002 0000"))


def test_record_is_36_big_endian_bytes():
    data = encode_record(1, 2, 0x80000004, [1, -1, 1000000, -5, 6, 7])
    assert len(data) == RECORD_SIZE == 36
    assert data[:12] == bytes.fromhex("00000001 00000002 80000004")
    assert struct.unpack(">i", data[16:20])[0] == -1


@given(UINT32, UINT32, UINT32, st.lists(INT32, min_size=6, max_size=6), st.integers(1, 4))
def test_records_round_trip(rdt, ft, status, counts, n):
    data = encode_record(rdt, ft, status, counts) * n
    recs = decode_records(data)
    assert len(recs) == n
    assert all((r.rdt_sequence, r.ft_sequence, r.status, list(r.counts)) == (rdt, ft, status, counts) for r in recs)


@given(st.binary(max_size=200))
def test_decode_never_raises_anything_but_rdt_decode_error(data):
    try:
        recs = decode_records(data)
    except RdtDecodeError:
        assert len(data) % RECORD_SIZE or not data
    else:
        assert len(recs) * RECORD_SIZE == len(data)


def test_status_word_bits_are_named():
    assert decode_status(0) == []
    word = StatusBit.ANY_ERROR | StatusBit.TEMPERATURE | StatusBit.BROKEN_GAGE
    assert decode_status(int(word)) == ["temperature", "broken_gage", "any_error"]
    assert decode_status(1 << 4) == ["bit4"]


def test_sequence_tracker_counts_loss_reorder_duplicates_and_wraps():
    t = SequenceTracker(max_gap=100, resync_after=5)
    assert t.classify(10) == ("new", 0)
    assert t.classify(11) == ("new", 0)
    assert t.classify(15) == ("new", 3)
    assert t.classify(13) == ("late", 0)
    assert t.classify(13) == ("duplicate", 0)
    assert t.classify(11) == ("duplicate", 0)
    assert t.classify(15) == ("duplicate", 0)
    assert t.classify(16) == ("new", 0)
    assert t.classify(16 + 10_000) == ("implausible", 0)
    t.reset()
    assert t.classify((1 << 32) - 1) == ("new", 0)
    assert t.classify(1) == ("new", 1)  # wrapped past 0


def test_sequence_tracker_follows_the_stream_after_a_run_of_rejects():
    t = SequenceTracker(max_gap=100, resync_after=5)
    t.classify(1_000_000)  # a corrupt record took the lead
    verdicts = [t.classify(seq)[0] for seq in range(20, 30)]
    assert verdicts[:4] == ["implausible"] * 4
    assert verdicts[4] == "resync"
    assert set(verdicts[5:]) == {"new"}


def test_calibration_xml_with_units_becomes_counts_per_si_unit():
    xml = "<netft><cfgcpf>1000</cfgcpf><cfgcpt>10</cfgcpt><scfgfu>kN</scfgfu><scfgtu>N-mm</scfgtu></netft>"
    cal = parse_calibration_xml(xml)
    # 1000 counts per kN = 1 count per N; 10 counts per N mm = 10000 counts per N m
    assert cal.counts_per_newton == pytest.approx(1.0)
    assert cal.counts_per_newton_metre == pytest.approx(10_000.0)
    assert cal.to_si([5, 0, 0, 20_000, 0, 0])[0] == pytest.approx(5.0)
    assert cal.to_si([5, 0, 0, 20_000, 0, 0])[3] == pytest.approx(2.0)


def test_emulator_xml_parses_back():
    cal = parse_calibration_xml(calibration_xml(1e6, 2e6, 1000))
    assert (cal.counts_per_newton, cal.counts_per_newton_metre) == (1e6, 2e6)


@pytest.mark.parametrize("xml, match", [
    ("<netft><cfgcpt>1</cfgcpt></netft>", "cfgcpf"),
    ("<netft><cfgcpf>x</cfgcpf><cfgcpt>1</cfgcpt></netft>", "not a number"),
    ("<netft><cfgcpf>0</cfgcpf><cfgcpt>1</cfgcpt></netft>", "positive"),
    ("<netft><cfgcpf>1</cfgcpf><cfgcpt>1</cfgcpt><scfgfu>furlong</scfgfu></netft>", "unknown force unit"),
    ("<netft", "not valid XML"),
])
def test_bad_calibration_is_refused_clearly(xml, match):
    with pytest.raises(CalibrationError, match=match):
        parse_calibration_xml(xml)


def test_overrides_win_and_missing_file_names_the_fix(tmp_path):
    cal = load_calibration(str(tmp_path / "missing.xml"), "127.0.0.1", 2e6, 3e6)
    assert cal == Calibration(2e6, 3e6, "config override")
    path = tmp_path / "netftapi2.xml"
    path.write_text(calibration_xml(1e6, 1e6, 1000))
    assert load_calibration(str(path), "127.0.0.1", counts_per_torque=5e5).counts_per_newton_metre == 5e5
    with pytest.raises(CalibrationError, match="counts_per_force"):
        load_calibration(str(tmp_path / "missing.xml"), "127.0.0.1")
