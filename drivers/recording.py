"""The recording format ``tracker-recording/1``: reader and writer.

A recording is a directory::

    recording.json   {"format": "tracker-recording/1", "camera": {camera_info fields},
                      "marker": {"tool_points": [[x, y, z] × 3], "color_bgr": [b, g, r]} | absent,
                      "T_base_cam": 4×4 | null, "T_tcp_tool": 4×4 | null,
                      "created": ISO 8601, "source": "render" | "opencv" | "depthai" | ...}
    frames.jsonl     one JSON object per line and frame:
                      {"seq": int, "t_ns": int, "image": "frames/000000.png",
                       "T_base_tcp": 4×4 (optional), "T_cam_tool_true": 4×4 (optional)}
    frames/*.png     8-bit BGR or grey, lossless

Matrices are nested lists, row-major, metres. ``seq`` and ``t_ns`` strictly increase.
The writer puts each PNG in place (write, then rename) before appending its line, and
flushes every line, so a crash leaves a readable prefix; the reader ignores a last line
without its newline (the one a crash can cut). Everything else that is wrong is an
:class:`InputError` naming the file, the line or seq, and the field.
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import shutil
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker import camera_info
from tracker.camera import CameraModel, image_size_problem
from tracker.errors import InputError
from tracker.marks import bgr_problem, points_problem
from tracker.transforms import rigid_problem

FORMAT = "tracker-recording/1"


@dataclass(frozen=True)
class FrameRecord:
    """One line of frames.jsonl."""

    seq: int
    t_ns: int
    image: str
    T_base_tcp: NDArray[np.float64] | None = None
    T_cam_tool_true: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class Marker:
    tool_points: NDArray[np.float64]  # (3, 3) tool frame, metres
    color_bgr: tuple[int, int, int]


#: Longest line of frames.jsonl (bytes): a frame's line with both matrices is ~1 KB.
MAX_LINE_BYTES = 64 * 1024
#: Largest recording.json (bytes): a camera_info and a few matrices.
MAX_META_BYTES = 1 << 20
#: Longest frame image path (characters).
MAX_PATH_CHARS = 1024
#: seq and t_ns are 64-bit integers (t_ns: ns of a monotonic clock).
_INT64 = (-(2**63), 2**63 - 1)
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: PNG colour types read as 8-bit grey, BGR (palette too) or BGRA.
_PNG_COLOUR_TYPES = {0: "grey", 2: "RGB", 3: "palette", 6: "RGBA"}


def _matrix(value: Any, where: str, key: str) -> NDArray | None:
    if value is None:
        return None
    try:
        problem = rigid_problem(value)
    except OverflowError:  # an integer beyond any float
        problem = "a number too large"
    if problem is not None:
        raise InputError(f"{where}: {key}: {problem}")
    return np.array(value, dtype=np.float64)


def _int(value: Any, where: str, key: str, lo: int = _INT64[0]) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise InputError(f"{where}: {key}: expected an integer, got {_short(value)}")
    if not lo <= value <= _INT64[1]:
        raise InputError(f"{where}: {key}: {_short(value)} is not a 64-bit integer ≥ {lo}")
    return value


def _short(v: Any, limit: int = 60) -> str:
    """``repr(v)``, cut to ``limit`` characters (a 400-digit number stays one short line)."""
    r = repr(v)
    return r if len(r) <= limit else f"{r[: limit - 12]}… ({len(r)} chars)"


def _json(raw: bytes, where: str) -> Any:
    """One JSON document; what is not (bad UTF-8, bad JSON, a number of more digits than
    Python converts, nesting beyond the recursion limit) is an InputError naming ``where``."""
    try:
        return json.loads(raw)
    except (ValueError, RecursionError) as e:  # JSONDecodeError and UnicodeDecodeError too
        raise InputError(f"{where}: not valid JSON ({e.__class__.__name__})") from None


def _png_header(data: bytes) -> tuple[int, int, int, int] | None:
    """(width, height, bit depth, colour type) from a PNG's IHDR, or None if ``data`` is
    not a PNG: read before decoding, so a small file that would decode to gigabytes is
    refused for what it says it is."""
    if len(data) < 26 or data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", data[16:24])
    return w, h, data[24], data[25]


class Recording:
    """A validated recording. Frame records are parsed at open; images load on demand."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        meta_path = self.path / "recording.json"
        if not self.path.is_dir():
            raise InputError(f"{self.path}: not a recording directory")
        if not meta_path.is_file():
            raise InputError(f"{meta_path}: missing")
        with meta_path.open("rb") as fh:
            data = fh.read(MAX_META_BYTES + 1)
        if len(data) > MAX_META_BYTES:
            raise InputError(f"{meta_path}: larger than {MAX_META_BYTES >> 20} MiB")
        meta = _json(data, str(meta_path))
        if not isinstance(meta, dict):
            raise InputError(f"{meta_path}: expected a JSON object")
        if meta.get("format") != FORMAT:
            raise InputError(
                f"{meta_path}: format: expected {FORMAT!r}, got {meta.get('format')!r}"
            )
        self.meta = meta
        self.camera: CameraModel = camera_info.from_dict(meta.get("camera"), f"{meta_path}: camera")
        if (p := image_size_problem(self.camera.width, self.camera.height)) is not None:
            raise InputError(f"{meta_path}: camera: {p}")
        # Frames are read only from inside the folder: a symlink out of it is refused.
        self._root = self.path.resolve()
        self.T_base_cam = _matrix(meta.get("T_base_cam"), str(meta_path), "T_base_cam")
        self.T_tcp_tool = _matrix(meta.get("T_tcp_tool"), str(meta_path), "T_tcp_tool")
        self.marker = self._marker(meta.get("marker"), str(meta_path))
        self.source = str(meta.get("source", "unknown"))
        self.frames: list[FrameRecord] = self._frames()

    @staticmethod
    def _marker(m: Any, where: str) -> Marker | None:
        if m is None:
            return None
        if not isinstance(m, dict):
            raise InputError(f"{where}: marker: expected an object")
        pts, col = m.get("tool_points"), m.get("color_bgr")
        if (problem := points_problem(pts)) is not None:
            raise InputError(f"{where}: marker.tool_points: {problem}")
        if (problem := bgr_problem(col)) is not None:
            raise InputError(f"{where}: marker.color_bgr: {problem}")
        return Marker(np.array(pts, dtype=np.float64), (col[0], col[1], col[2]))

    def _frames(self) -> list[FrameRecord]:
        fp = self.path / "frames.jsonl"
        if not fp.is_file():
            raise InputError(f"{fp}: missing")
        out: list[FrameRecord] = []
        for no, raw in _lines(fp):
            if not raw.strip():
                continue
            where = f"{fp}:{no}"
            obj = _json(raw, where)
            if not isinstance(obj, dict):
                raise InputError(f"{where}: expected a JSON object")
            seq = _int(obj.get("seq"), where, "seq", lo=0)
            where = f"{fp}:{no} (seq {seq})"
            t_ns = _int(obj.get("t_ns"), where, "t_ns")
            img = obj.get("image")
            if (
                not isinstance(img, str)
                or not img
                or len(img) > MAX_PATH_CHARS
                or "\0" in img
                or Path(img).is_absolute()
                or ".." in Path(img).parts
            ):
                raise InputError(f"{where}: image: expected a relative path, got {_short(img)}")
            if out and seq <= out[-1].seq:
                raise InputError(f"{where}: seq: {seq} not after {out[-1].seq}")
            if out and t_ns <= out[-1].t_ns:
                raise InputError(
                    f"{where}: t_ns: {t_ns} not after {out[-1].t_ns} (timestamps must increase)"
                )
            out.append(
                FrameRecord(
                    seq, t_ns, img,
                    _matrix(obj.get("T_base_tcp"), where, "T_base_tcp"),
                    _matrix(obj.get("T_cam_tool_true"), where, "T_cam_tool_true"),
                )
            )  # fmt: skip
        if not out:
            raise InputError(f"{fp}: no frames")
        return out

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def duration_s(self) -> float:
        return (self.frames[-1].t_ns - self.frames[0].t_ns) / 1e9

    def image(self, i: int) -> NDArray[np.uint8]:
        """Decoded image of frame i (by position); InputError naming the seq if bad.

        Only a PNG inside the recording's folder, of the camera's size and 8 bits deep, is
        decoded: the size is read from its header first, so no file costs more memory than
        a frame of the camera."""
        rec = self.frames[i]
        where = f"{self.path}: seq {rec.seq}: {rec.image}"
        data = self._png_bytes(rec.image, where)
        header = _png_header(data)
        if header is None:
            raise InputError(f"{where}: not a PNG")
        w, h, depth, colour = header
        cam_w, cam_h = self.camera.width, self.camera.height
        if (w, h) != (cam_w, cam_h):
            raise InputError(f"{where}: size {w}×{h}, camera is {cam_w}×{cam_h}")
        if depth != 8 or colour not in _PNG_COLOUR_TYPES:
            raise InputError(f"{where}: a {depth}-bit PNG of colour type {colour}, expected 8-bit "
                             "grey, RGB or RGBA")  # fmt: skip
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint8 or img.shape[:2] != (cam_h, cam_w):
            raise InputError(f"{where}: cannot decode as 8-bit PNG")
        if img.ndim == 3 and img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)  # a copy: the BGRA buffer is freed
        return img

    def _png_bytes(self, name: str, where: str) -> bytes:
        """The file ``name`` of the recording, read whole: refused when it resolves outside
        the recording's folder (a symlink out of it), or is larger than any PNG of a
        camera frame can be."""
        # Stored (incompressible) 8-bit RGBA plus the row filters and chunk overhead.
        limit = self.camera.width * self.camera.height * 4 * 2 + (1 << 20)
        try:
            p = (self.path / name).resolve()
            if not p.is_relative_to(self._root):
                raise InputError(f"{where}: outside the recording (it is {p})")
            if not p.is_file():
                raise InputError(f"{where}: missing")
            with p.open("rb") as fh:
                data = fh.read(limit + 1)
        except OSError as e:  # a name too long, a loop of symlinks, no permission, ...
            raise InputError(
                f"{where}: cannot read ({e.strerror or e.__class__.__name__})"
            ) from None
        if len(data) > limit:
            raise InputError(f"{where}: larger than any PNG of a frame ({limit} bytes)")
        return data

    def check_images(self) -> None:
        """Decode every image (slow); raises on the first bad one."""
        for i in range(len(self.frames)):
            self.image(i)

    def __iter__(self) -> Iterator[tuple[FrameRecord, NDArray[np.uint8]]]:
        for i, rec in enumerate(self.frames):
            yield rec, self.image(i)


def _lines(fp: Path) -> Iterator[tuple[int, bytes]]:
    """(line number, line) of frames.jsonl, each at most :data:`MAX_LINE_BYTES`; a last
    line without its newline (the one a crash can cut) is left out."""
    with fp.open("rb") as fh:
        for no in itertools.count(1):
            raw = fh.readline(MAX_LINE_BYTES + 1)
            if len(raw) > MAX_LINE_BYTES:
                raise InputError(f"{fp}:{no}: longer than {MAX_LINE_BYTES} bytes")
            if not raw.endswith(b"\n"):
                return  # the end, or a line cut by a crash: not counted
            yield no, raw


def _why_not_written(folder: Path) -> str:
    """Why OpenCV could not write a file in ``folder`` (it only says it did not)."""
    try:
        if shutil.disk_usage(folder).free < (1 << 20):
            return " (the disk is full)"
    except OSError as e:
        return f" ({e.strerror})"
    return ""


def _mat(a: NDArray | None) -> list | None:
    return None if a is None else [[float(v) for v in row] for row in np.asarray(a)]


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


#: PNG as the writer encodes it: deflate level 1, Huffman codes only, the "sub" filter on
#: every row. Lossless like any PNG; measured on rendered noisy frames, 2.2× faster to
#: encode than level 1 with zlib's defaults and adaptive filters (640×480 BGR: 11.7
#: against 25.6 ms; 1280×720: 37.6 against 74 ms) and no larger (569 against 595 kB).
PNG_PARAMS = (
    cv2.IMWRITE_PNG_COMPRESSION, 1,
    cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB,
    cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
)  # fmt: skip


class RecordingWriter:
    """Writes a recording from background threads so a live camera is never held up.

    ``write()`` queues a frame and returns at once; when the queue is full the frame is
    dropped and counted (``dropped``) rather than blocking the caller. ``encoders``
    threads encode and write the PNGs side by side (OpenCV releases the interpreter
    while it encodes, so they use as many cores), and ``frames.jsonl`` gets each
    frame's line in the order the frames were queued. ``close()`` drains the queue.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        camera: CameraModel,
        *,
        marker: Marker | None = None,
        T_base_cam: NDArray | None = None,
        T_tcp_tool: NDArray | None = None,
        source: str = "render",
        queue_size: int = 256,
        encoders: int = 2,
        queue_mb: float = 512.0,
    ) -> None:
        self.path = Path(path)
        (self.path / "frames").mkdir(parents=True, exist_ok=True)
        meta: dict[str, Any] = {
            "format": FORMAT,
            "camera": camera_info.to_dict(camera),
            "T_base_cam": _mat(T_base_cam),
            "T_tcp_tool": _mat(T_tcp_tool),
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "source": source,
        }
        if marker is not None:
            meta["marker"] = {
                "tool_points": [[float(v) for v in p] for p in marker.tool_points],
                "color_bgr": [int(c) for c in marker.color_bgr],
            }
        _atomic_write(self.path / "recording.json", json.dumps(meta, indent=1) + "\n")
        self._lines = open(self.path / "frames.jsonl", "w", encoding="utf-8")  # noqa: SIM115
        if encoders < 1:
            raise ValueError(f"RecordingWriter: encoders must be ≥ 1, got {encoders}")
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        # Frames wait as raw images: bounded in bytes too (256 frames of 1280×720 BGR
        # would be 700 MB).
        self._queue_bytes, self._max_queue_bytes = 0, int(queue_mb * 1e6)
        self._seq = 0
        self._last_t: int | None = None
        self._queued = 0  # tickets: the order frames were queued in
        self._done: dict[int, dict[str, Any]] = {}  # lines written out of order, by ticket
        self._next_line = 0
        self._lock = threading.Lock()
        self.written = 0
        self.dropped = 0
        self.error: BaseException | None = None
        self._threads = [
            threading.Thread(target=self._run, name=f"recording-writer-{k}", daemon=True)
            for k in range(encoders)
        ]
        for t in self._threads:
            t.start()

    def write(
        self,
        image: NDArray[np.uint8],
        t_ns: int,
        *,
        seq: int | None = None,
        T_base_tcp: NDArray | None = None,
        T_cam_tool_true: NDArray | None = None,
        block: bool = False,
    ) -> bool:
        """Queue one frame; False if it was dropped (queue full or writer failed).

        block: wait for room instead of dropping (offline writers); a writer that has
        failed raises its error here then.
        """
        if self.error is not None:
            if block:
                raise OSError(f"{self.path}: recording failed: {self.error}") from self.error
            self.dropped += 1
            return False
        seq = self._seq if seq is None else int(seq)
        if (seq < self._seq) or (self._last_t is not None and t_ns <= self._last_t):
            raise ValueError(f"recording: seq and t_ns must increase (seq {seq}, t_ns {t_ns})")
        item = (self._queued, seq, int(t_ns), image, _mat(T_base_tcp), _mat(T_cam_tool_true))
        with self._lock:  # (an offline writer waits on the frame count alone)
            if not block and self._queue_bytes + image.nbytes > self._max_queue_bytes:
                self.dropped += 1
                return False
            self._queue_bytes += image.nbytes
        try:
            if block:
                while self.error is None:
                    try:
                        self._q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self.error is not None:
                    raise OSError(f"{self.path}: recording failed: {self.error}") from self.error
            else:
                self._q.put_nowait(item)
        except queue.Full:
            with self._lock:
                self._queue_bytes -= image.nbytes
            self.dropped += 1
            return False
        self._seq, self._last_t = seq + 1, int(t_ns)
        self._queued += 1
        return True

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            if self.error is not None:
                continue
            ticket, seq, t_ns, image, T_tcp, T_true = item
            try:
                self._encode(ticket, seq, t_ns, image, T_tcp, T_true)
            except BaseException as e:  # reported through .error and close()
                self.error = e
            finally:
                with self._lock:
                    self._queue_bytes -= image.nbytes

    def _encode(
        self,
        ticket: int,
        seq: int,
        t_ns: int,
        image: NDArray,
        T_tcp: list | None,
        T_true: list | None,
    ) -> None:
        """One frame's PNG (written under a temporary name, then renamed), then its line."""
        name = f"frames/{seq:06d}.png"
        final = self.path / name
        tmp = final.with_name(f".{final.name}.tmp.png")
        if not cv2.imwrite(str(tmp), image, PNG_PARAMS):
            raise OSError(f"cannot write {tmp}{_why_not_written(self.path)}")
        os.replace(tmp, final)
        rec: dict[str, Any] = {"seq": seq, "t_ns": t_ns, "image": name}
        if T_tcp is not None:
            rec["T_base_tcp"] = T_tcp
        if T_true is not None:
            rec["T_cam_tool_true"] = T_true
        self._commit(ticket, rec)

    def _commit(self, ticket: int, rec: dict[str, Any]) -> None:
        """The frame's line, once every frame queued before it has its own: the index
        stays in order, and a frame written but not indexed is not part of the recording
        (a failed writer leaves a valid prefix)."""
        with self._lock:
            self._done[ticket] = rec
            while self.error is None and self._next_line in self._done:
                line = self._done.pop(self._next_line)
                self._lines.write(json.dumps(line, separators=(",", ":")) + "\n")
                self._next_line += 1
                self.written += 1
            self._lines.flush()

    def close(self) -> None:
        """Write everything queued, then close; re-raises a write error."""
        alive = [t for t in self._threads if t.is_alive()]
        for _ in alive:
            self._q.put(None)
        for t in alive:
            t.join()
        if not self._lines.closed:
            self._lines.close()
        if self.error is not None:
            raise OSError(f"{self.path}: recording failed: {self.error}") from self.error

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
