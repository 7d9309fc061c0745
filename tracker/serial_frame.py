"""The serial wire format: one ``tracker.pose/1`` message as a fixed 96-byte binary frame.

A frame (version 1), little-endian, every field at its natural alignment (so a C struct
of these types has no padding and ``sizeof`` is 96; ``docs/serial-protocol.md`` has the
table, a worked example and a C decoder)::

    off  size  type      field
      0     2  u8[2]     sync: 0xA5 0x5A
      2     1  u8        version: 1
      3     1  u8        length: 96 (the whole frame, sync and CRC included)
      4     4  u32       seq: the pose's frame number, mod 2^32
      8     8  u64       run_id: the daemon's run (its 16 hex digits as a number)
     16     8  u64       t_capture_ns: capture time, monotonic ns of the tracker's host
     24     1  u8        status: 0 ok, 1 degraded, 2 ambiguous, 3 lost
     25     1  u8        frame: 0 none, 1 base, 2 camera
     26     1  u8        reason: REASON_CODES (0: none, 255: a word this table lacks)
     27     1  u8        flags: FLAG_* bits
     28    12  f32[3]    position x, y, z (m) in ``frame``; 0 without a pose
     40    16  f32[4]    quaternion x, y, z, w in ``frame``; all 0 without a pose
     56    12  f32[3]    σ of x, y, z (m): √ of the covariance's diagonal; +inf unknown
     68    12  f32[3]    σ of the rotation about X, Y, Z (rad); +inf unknown
     80     4  u32       trigger_seq: the attached trigger pulse's number (FLAG_TRIGGER)
     84     4  u32       trigger_delay_ns: t_capture_ns − the pulse's time (FLAG_TRIGGER)
     88     4  u32       latency_us: t_publish_ns − t_capture_ns, µs (saturates)
     92     4  u32       crc: CRC-32/ISO-HDLC of bytes 0–91

float32 for the pose: its 24-bit mantissa rounds a coordinate within 10 m of the origin
to 0.5 µm and a quaternion component to 3e-8 (an angle of 1e-7 rad) — far below what the
tracker measures (tenths of a mm) — and a PLC's REAL or a Cortex-M4F's FPU takes it as it
is, where float64 would be emulated in software. The CRC is zlib's CRC-32 (reflected
polynomial 0xEDB88320, init and final XOR 0xFFFFFFFF; ``crc32(b"123456789") = 0xCBF43926``):
Hamming distance 4 over a frame this long, against CRC-16's 4 only up to 32 kbit but with
a 1-in-65536 chance of accepting random garbage, which a resynchronising reader meets at
every false sync.

Pure: bytes in, bytes out. :class:`StreamDecoder` resynchronises on a byte stream:
garbage, partial frames and frames whose CRC fails are skipped and counted, never decoded
into a pose; a frame whose CRC holds but whose fields do not make a pose (an unknown
status, a NaN, a pose without a frame) is counted as ``invalid`` and skipped too.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from tracker.detect.reasons import Reason
from tracker.schema import Status

SYNC = b"\xa5\x5a"
VERSION = 1
FRAME_BYTES = 96
#: Everything after the sync and before the CRC, as struct packs it ("<": no padding).
_BODY = struct.Struct("<BBIQQBBBB3f4f3f3fIII")
_CRC = struct.Struct("<I")
assert len(SYNC) + _BODY.size + _CRC.size == FRAME_BYTES

STATUS_CODES = {Status.OK: 0, Status.DEGRADED: 1, Status.AMBIGUOUS: 2, Status.LOST: 3}
FRAME_CODES = {None: 0, "base": 1, "camera": 2}

#: ``quality.reason`` → its code on the wire. Part of the format: codes are only added.
REASON_CODES: dict[str | None, int] = {
    None: 0,
    # the detector's (lost): tracker.detect.reasons.Reason, in its order
    **{r.value: i for i, r in enumerate(Reason, start=1)},
    "no_pose": 13,
    # ambiguous
    "no_prior": 20,
    "bad_prior": 21,
    "prior_far": 22,
    "continuity_far": 23,
    "prior_undecided": 24,
    "continuity_undecided": 25,
    # degraded
    "near_singular": 30,
    "close_solutions": 31,
    "uncertain": 32,
    "weak_detection": 33,
    "saturated": 34,
}
#: A reason word this table does not know yet (a newer tracker): sent as this code.
REASON_OTHER = 255
_REASON_WORDS = {code: word for word, code in REASON_CODES.items()}

#: flags: σ fields are finite (the message had a covariance).
FLAG_COVARIANCE = 1 << 0
#: trigger_seq and trigger_delay_ns hold the trigger pulse attached to this frame.
FLAG_TRIGGER = 1 << 1
#: quality.saturated: the mark or its plate overexposed.
FLAG_SATURATED = 1 << 2
#: quality.selected_by is "prior" (else continuity, or no pose).
FLAG_BY_PRIOR = 1 << 3
#: quality.branches_merged.
FLAG_MERGED = 1 << 4
_FLAGS_KNOWN = (1 << 5) - 1

_U32 = (1 << 32) - 1
_INF = math.inf
_F32_MAX_SQ = 3.4028234663852886e38**2  # the largest float32, squared
_NO_POSE = (0.0,) * 7
_NO_SIGMA = (_INF,) * 6


def _sigmas(cov: list | None) -> tuple[float, ...] | None:
    """√ of the diagonal of a row-major 6×6 covariance (36 numbers), or None: without
    one, and where a σ is beyond float32 (a direction barely measured), since the frame
    carries σ only when all six are finite (FLAG_COVARIANCE)."""
    if cov is None or any(not c < _F32_MAX_SQ for c in cov[::7]):
        return None
    return tuple(math.sqrt(c) for c in cov[::7])


def encode_pose(msg: dict, trigger: tuple[int, int] | None = None) -> bytes:
    """One ``tracker.pose/1`` message (as the daemon makes it: valid) as a 96-byte frame.

    ``trigger``: ``(trigger_seq, t_trigger_ns)`` of the pulse attached to the frame;
    None: the message's ``quality.trigger_seq``/``trigger_t_ns`` if it has them, else no
    trigger. A covariance with a σ beyond float32 is sent as none (σ +inf, flag clear)."""
    q = msg.get("quality") or {}
    status = STATUS_CODES[Status(msg["status"])]
    frame = FRAME_CODES[msg.get("frame")]
    reason = REASON_CODES.get(q.get("reason"), REASON_OTHER)
    flags = 0
    pose = _NO_POSE
    if msg.get("position") is not None:
        pose = (*msg["position"], *msg["quaternion_xyzw"])
    sig = _sigmas(msg.get("covariance"))
    if sig is None:
        sig = _NO_SIGMA
    else:
        flags |= FLAG_COVARIANCE
    if trigger is None and q.get("trigger_seq") is not None:
        trigger = (q["trigger_seq"], q["trigger_t_ns"])
    t_capture = int(msg["t_capture_ns"])
    trig_seq = trig_delay = 0
    if trigger is not None:
        flags |= FLAG_TRIGGER
        trig_seq = trigger[0] & _U32
        trig_delay = min(max(t_capture - int(trigger[1]), 0), _U32)
    flags |= FLAG_SATURATED * bool(q.get("saturated"))
    flags |= FLAG_BY_PRIOR * (q.get("selected_by") == "prior")
    flags |= FLAG_MERGED * bool(q.get("branches_merged"))
    latency_us = min(max((int(msg["t_publish_ns"]) - t_capture) // 1000, 0), _U32)
    body = _BODY.pack(
        VERSION, FRAME_BYTES, int(msg["seq"]) & _U32, int(msg["run_id"], 16), t_capture,
        status, frame, reason, flags, *pose, *sig, trig_seq, trig_delay, latency_us,
    )  # fmt: skip
    head = SYNC + body
    return head + _CRC.pack(zlib.crc32(head))


@dataclass(frozen=True)
class SerialPose:
    """One decoded frame. ``position`` (3,) m and ``quaternion_xyzw`` (4,) are of the tool
    in ``frame`` (``"base"`` or ``"camera"``), None without a pose (``ambiguous``,
    ``lost``); ``sigma_position_m`` (3,) m and ``sigma_rotation_rad`` (3,) rad per axis of
    ``frame``, None when unknown. ``trigger_seq``/``trigger_delay_ns`` None when no pulse
    was attached. float32 values widened to float64."""

    seq: int
    run_id: str
    t_capture_ns: int
    status: Status
    frame: str | None
    reason: str | None
    flags: int
    position: np.ndarray | None
    quaternion_xyzw: np.ndarray | None
    sigma_position_m: np.ndarray | None
    sigma_rotation_rad: np.ndarray | None
    trigger_seq: int | None
    trigger_delay_ns: int | None
    latency_us: int

    @property
    def ok(self) -> bool:
        """A pose was chosen (status ok or degraded)."""
        return self.position is not None


_STATUSES = {code: s for s, code in STATUS_CODES.items()}
_FRAMES = {code: f for f, code in FRAME_CODES.items()}


def decode_frame(frame: bytes) -> SerialPose:
    """One whole frame (96 bytes) as a :class:`SerialPose`; ValueError naming what is
    wrong (sync, version, length, CRC, a field) and nothing else."""
    if len(frame) != FRAME_BYTES:
        raise ValueError(f"{len(frame)} bytes, a frame has {FRAME_BYTES}")
    if frame[:2] != SYNC:
        raise ValueError("no sync bytes")
    if frame[2] != VERSION or frame[3] != FRAME_BYTES:
        raise ValueError(f"version {frame[2]}, length {frame[3]}: not version 1")
    if zlib.crc32(frame[:-4]) != _CRC.unpack_from(frame, FRAME_BYTES - 4)[0]:
        raise ValueError("CRC mismatch")
    return _fields(_BODY.unpack_from(frame, 2))


def _fields(v: tuple) -> SerialPose:
    """The unpacked body of a frame whose CRC holds, checked field by field."""
    _, _, seq, run_id, t_capture, status, frame, reason, flags = v[:9]
    pose, sig, (trig_seq, trig_delay, latency_us) = v[9:16], v[16:22], v[22:25]
    if status not in _STATUSES:
        raise ValueError(f"status code {status}")
    if frame not in _FRAMES:
        raise ValueError(f"frame code {frame}")
    if reason not in _REASON_WORDS and reason != REASON_OTHER:
        raise ValueError(f"reason code {reason}")
    if flags & ~_FLAGS_KNOWN:
        raise ValueError(f"flags {flags:#x}: unknown bits")
    st = _STATUSES[status]
    if st.chosen != (frame != 0):
        raise ValueError(f"status {st} with frame code {frame}")
    if not all(map(math.isfinite, pose)):
        raise ValueError("a pose component is not finite")
    position = quat = None
    if st.chosen:
        norm = math.hypot(*pose[3:])
        if abs(norm - 1.0) > 1e-5:  # float32 rounding is ~1e-7
            raise ValueError(f"quaternion norm {norm:.6g}, not 1")
        position, quat = np.array(pose[:3]), np.array(pose[3:])
    elif any(pose):
        raise ValueError(f"status {st} carries a pose")
    has_cov = bool(flags & FLAG_COVARIANCE)
    if has_cov and not (all(map(math.isfinite, sig)) and all(s >= 0 for s in sig)):
        raise ValueError("σ not finite and ≥ 0 with FLAG_COVARIANCE")
    if has_cov and not st.chosen:
        raise ValueError(f"σ given with status {st}")
    trig = bool(flags & FLAG_TRIGGER)
    return SerialPose(
        seq=seq, run_id=f"{run_id:016x}", t_capture_ns=t_capture, status=st,
        frame=_FRAMES[frame], reason=_REASON_WORDS.get(reason, "other"), flags=flags,
        position=position, quaternion_xyzw=quat,
        sigma_position_m=np.array(sig[:3]) if has_cov else None,
        sigma_rotation_rad=np.array(sig[3:]) if has_cov else None,
        trigger_seq=trig_seq if trig else None, trigger_delay_ns=trig_delay if trig else None,
        latency_us=latency_us,
    )  # fmt: skip


@dataclass
class DecoderCounts:
    """What a :class:`StreamDecoder` has seen. ``skipped_bytes``: bytes that were not part
    of a good frame (garbage, the rest of a broken frame); ``bad_crc``: candidate frames
    (sync, version, length right) whose CRC failed; ``invalid``: CRC right, fields not a
    pose; ``bad_header``: a sync followed by an unknown version or length."""

    frames: int = 0
    skipped_bytes: int = 0
    bad_crc: int = 0
    invalid: int = 0
    bad_header: int = 0
    last_problem: str | None = field(default=None)


class StreamDecoder:
    """Frames out of a byte stream, in whatever pieces it arrives.

    ``feed(data)`` returns the poses completed by ``data``. After anything that is not a
    good frame the decoder moves on by one byte and looks for the next sync, so a frame
    that starts inside garbage or inside a broken frame is still found; nothing is
    buffered beyond one frame's worth."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.counts = DecoderCounts()

    def feed(self, data: bytes) -> list[SerialPose]:
        buf, c, out = self._buf, self.counts, []
        buf += data
        while True:
            i = buf.find(SYNC)
            if i < 0:
                # Keep a last 0xA5: it may be the first half of a sync.
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                c.skipped_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                return out
            if i:
                c.skipped_bytes += i
                del buf[:i]
            if len(buf) < 4:
                return out
            if buf[2] != VERSION or buf[3] != FRAME_BYTES:
                c.bad_header += 1
                c.skipped_bytes += 1
                del buf[:1]
                continue
            if len(buf) < FRAME_BYTES:
                return out
            frame = bytes(buf[:FRAME_BYTES])
            try:
                pose = decode_frame(frame)
            except ValueError as e:
                if str(e) == "CRC mismatch":
                    c.bad_crc += 1
                else:
                    c.invalid += 1
                c.last_problem = str(e)
                c.skipped_bytes += 1
                del buf[:1]
                continue
            c.frames += 1
            out.append(pose)
            del buf[:FRAME_BYTES]
