"""The serial frame: what goes in comes out (to float32), the documented example holds,
and nothing but an intact frame is ever decoded into a pose."""

from __future__ import annotations

import re
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from serial_helpers import KINDS, RUN_ID, message

from tracker.detect.reasons import Reason
from tracker.schema import Pose, Status
from tracker.serial_frame import (
    FLAG_BY_PRIOR,
    FLAG_COVARIANCE,
    FLAG_SATURATED,
    FLAG_TRIGGER,
    FRAME_BYTES,
    REASON_CODES,
    SYNC,
    StreamDecoder,
    decode_frame,
    encode_pose,
)

DOC = Path(__file__).parents[2] / "docs" / "serial-protocol.md"


@pytest.mark.parametrize(("status", "base"), KINDS)
def test_a_frame_decodes_to_the_pose_that_was_encoded(status, base):
    msg = message(status, base)
    assert Pose.from_message(msg)  # a message the daemon could send
    frame = encode_pose(msg, trigger=(41, msg["t_capture_ns"] - 1_500_000))
    assert len(frame) == FRAME_BYTES and frame[:2] == SYNC
    p = decode_frame(frame)
    assert (p.seq, p.run_id, p.t_capture_ns) == (7, RUN_ID, msg["t_capture_ns"])
    assert p.status == status and p.frame == msg["frame"]
    assert p.reason == msg["quality"].get("reason")
    assert p.latency_us == 2345
    assert (p.trigger_seq, p.trigger_delay_ns) == (41, 1_500_000) and p.flags & FLAG_TRIGGER
    if status.chosen:
        # float32: 0.5 µm over metres, 3e-8 on a unit quaternion
        assert np.allclose(p.position, msg["position"], atol=1e-6, rtol=0)
        assert np.allclose(p.quaternion_xyzw, msg["quaternion_xyzw"], atol=1e-7, rtol=0)
        diag = np.sqrt(np.diag(np.reshape(msg["covariance"], (6, 6))))
        assert np.allclose(np.r_[p.sigma_position_m, p.sigma_rotation_rad], diag, rtol=1e-6)
        assert p.flags & FLAG_COVARIANCE and p.flags & FLAG_BY_PRIOR
        assert bool(p.flags & FLAG_SATURATED) == (status == Status.DEGRADED)
        values = np.r_[p.position, p.quaternion_xyzw, p.sigma_position_m, p.sigma_rotation_rad]
        assert np.all(np.isfinite(values))
    else:
        assert p.position is p.quaternion_xyzw is p.sigma_position_m is None
        assert not p.flags & FLAG_COVARIANCE
        # the bytes carry zeros and +inf there, never a NaN
        f = struct.unpack_from("<13f", frame, 28)
        assert f[:7] == (0.0,) * 7 and all(x == float("inf") for x in f[7:])


def test_a_frame_without_trigger_or_covariance_says_so():
    msg = message(Status.OK, True)
    msg["covariance"] = None
    p = decode_frame(encode_pose(msg))
    assert p.trigger_seq is None and p.trigger_delay_ns is None and not p.flags & FLAG_TRIGGER
    assert p.sigma_position_m is None and p.sigma_rotation_rad is None
    # the daemon's trigger fields in quality are read when no trigger is passed
    msg["quality"] = {**msg["quality"], "trigger_seq": 3, "trigger_t_ns": msg["t_capture_ns"] - 9}
    p = decode_frame(encode_pose(msg))
    assert (p.trigger_seq, p.trigger_delay_ns) == (3, 9)


def test_a_sigma_beyond_float32_sends_no_covariance_and_the_pose_still_decodes():
    msg = message(Status.OK, True)
    cov = np.reshape(msg["covariance"], (6, 6)).copy()
    cov[5, 5] = 1e80  # a direction nothing measures: its σ is beyond float32
    msg["covariance"] = cov.ravel().tolist()
    p = decode_frame(encode_pose(msg))
    assert p.status == Status.OK and p.position is not None
    assert p.sigma_position_m is None and not p.flags & FLAG_COVARIANCE


def test_every_reason_word_has_its_own_code():
    codes = [c for w, c in REASON_CODES.items() if w is not None]
    assert len(set(codes)) == len(codes) and 0 not in codes and 255 not in codes
    assert {r.value for r in Reason} <= set(REASON_CODES)
    msg = message(Status.LOST, True)
    msg["quality"] = {"reason": "a_word_from_a_newer_tracker"}
    assert decode_frame(encode_pose(msg)).reason == "other"


def test_the_crc_is_crc32_iso_hdlc():
    assert zlib.crc32(b"123456789") == 0xCBF43926


def test_the_documented_example_frame_is_what_the_encoder_makes():
    text = DOC.read_text()
    block = re.search(r"<!-- example-frame -->\s*```text\n(.*?)```", text, re.S).group(1)
    doc_bytes = bytes.fromhex("".join(re.findall(r"\b[0-9a-f]{2}\b", block)))
    msg = message(Status.OK, True, seq=1234)
    frame = encode_pose(msg, trigger=(77, msg["t_capture_ns"] - 1_250_000))
    assert doc_bytes == frame
    crc = re.search(r"CRC-32 of\s+bytes 0–91 is `0x([0-9A-F]{8})`", text).group(1)
    assert int(crc, 16) == zlib.crc32(frame[:92])


def test_every_single_bit_flip_is_refused():
    frame = encode_pose(message(Status.OK, True))
    for i in range(FRAME_BYTES * 8):
        bad = bytearray(frame)
        bad[i // 8] ^= 1 << (i % 8)
        with pytest.raises(ValueError):
            decode_frame(bytes(bad))
        d = StreamDecoder()
        assert d.feed(bytes(bad)) == []


def test_a_crc_that_holds_over_fields_that_are_no_pose_is_refused():
    frame = bytearray(encode_pose(message(Status.LOST, True)))
    frame[24] = 9  # status 9
    frame[92:] = struct.pack("<I", zlib.crc32(frame[:92]))
    d = StreamDecoder()
    assert d.feed(bytes(frame)) == [] and d.counts.invalid == 1 and d.counts.bad_crc == 0
    frame = bytearray(encode_pose(message(Status.OK, True)))
    frame[28:32] = struct.pack("<f", float("nan"))
    frame[92:] = struct.pack("<I", zlib.crc32(frame[:92]))
    assert d.feed(bytes(frame)) == [] and d.counts.invalid == 2


def test_the_decoder_resynchronises_after_garbage_and_broken_frames():
    msgs = [message(s, b, seq=i) for i, (s, b) in enumerate(KINDS * 3)]
    frames = [encode_pose(m) for m in msgs]
    rng = np.random.default_rng(4)
    stream, expect, flipped = bytearray(), [], 0
    for i, f in enumerate(frames):
        stream += rng.integers(0, 256, rng.integers(0, 40), dtype=np.uint8).tobytes()
        stream += SYNC * (i % 3)  # false syncs in the garbage
        if i % 4 == 1:
            bad = bytearray(f)
            bad[rng.integers(4, FRAME_BYTES)] ^= 0x10
            stream += bad
            flipped += 1
        elif i % 4 == 3:
            stream += f[: rng.integers(1, FRAME_BYTES)]  # cut short: a partial frame
        else:
            stream += f
            expect.append(i)
    d = StreamDecoder()
    got = []
    cuts = np.sort(rng.integers(0, len(stream), 40))
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(stream)], strict=True):
        got += d.feed(bytes(stream[a:b]))  # the stream in arbitrary pieces
    assert [p.seq for p in got] == expect
    for p in got:
        assert p.status == msgs[p.seq]["status"]
    c = d.counts
    assert c.frames == len(expect) and c.bad_crc >= flipped
    assert c.skipped_bytes >= len(stream) - len(expect) * FRAME_BYTES - FRAME_BYTES


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_decode_into_a_pose_or_raise(data):
    d = StreamDecoder()
    assert d.feed(data) == []
    assert d.counts.skipped_bytes <= len(data)
