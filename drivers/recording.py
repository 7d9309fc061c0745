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

import json
import os
import queue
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
from tracker.camera import CameraModel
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


def _matrix(value: Any, where: str, key: str) -> NDArray | None:
    if value is None:
        return None
    problem = rigid_problem(value)
    if problem is not None:
        raise InputError(f"{where}: {key}: {problem}")
    return np.array(value, dtype=np.float64)


def _int(value: Any, where: str, key: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise InputError(f"{where}: {key}: expected an integer, got {value!r}")
    return value


class Recording:
    """A validated recording. Frame records are parsed at open; images load on demand."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        meta_path = self.path / "recording.json"
        if not self.path.is_dir():
            raise InputError(f"{self.path}: not a recording directory")
        if not meta_path.is_file():
            raise InputError(f"{meta_path}: missing")
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InputError(f"{meta_path}: not valid JSON ({e.__class__.__name__})") from None
        if not isinstance(meta, dict):
            raise InputError(f"{meta_path}: expected a JSON object")
        if meta.get("format") != FORMAT:
            raise InputError(
                f"{meta_path}: format: expected {FORMAT!r}, got {meta.get('format')!r}"
            )
        self.meta = meta
        self.camera: CameraModel = camera_info.from_dict(meta.get("camera"), f"{meta_path}: camera")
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
        data = fp.read_bytes()
        lines = data.split(b"\n")
        if lines and lines[-1] != b"":
            lines = lines[:-1]  # a line cut by a crash: not counted
        out: list[FrameRecord] = []
        for no, raw in enumerate(lines, start=1):
            if not raw.strip():
                continue
            where = f"{fp}:{no}"
            try:
                obj = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise InputError(f"{where}: not valid JSON") from None
            if not isinstance(obj, dict):
                raise InputError(f"{where}: expected a JSON object")
            seq = _int(obj.get("seq"), where, "seq")
            where = f"{fp}:{no} (seq {seq})"
            t_ns = _int(obj.get("t_ns"), where, "t_ns")
            img = obj.get("image")
            if (
                not isinstance(img, str)
                or not img
                or Path(img).is_absolute()
                or ".." in Path(img).parts
            ):
                raise InputError(f"{where}: image: expected a relative path, got {img!r}")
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
        """Decoded image of frame i (by position); InputError naming the seq if bad."""
        rec = self.frames[i]
        p = self.path / rec.image
        if not p.is_file():
            raise InputError(f"{self.path}: seq {rec.seq}: {rec.image}: missing")
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint8 or img.ndim not in (2, 3):
            raise InputError(f"{self.path}: seq {rec.seq}: {rec.image}: cannot decode as 8-bit PNG")
        if img.shape[:2] != (self.camera.height, self.camera.width):
            raise InputError(
                f"{self.path}: seq {rec.seq}: {rec.image}: size {img.shape[1]}×{img.shape[0]}, "
                f"camera is {self.camera.width}×{self.camera.height}"
            )
        if img.ndim == 3 and img.shape[2] == 4:
            img = img[:, :, :3]
        return img

    def check_images(self) -> None:
        """Decode every image (slow); raises on the first bad one."""
        for i in range(len(self.frames)):
            self.image(i)

    def __iter__(self) -> Iterator[tuple[FrameRecord, NDArray[np.uint8]]]:
        for i, rec in enumerate(self.frames):
            yield rec, self.image(i)


def _mat(a: NDArray | None) -> list | None:
    return None if a is None else [[float(v) for v in row] for row in np.asarray(a)]


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


class RecordingWriter:
    """Writes a recording from a background thread so a live camera is never held up.

    ``write()`` queues a frame and returns at once; when the queue is full the frame is
    dropped and counted (``dropped``) rather than blocking the caller. ``close()``
    drains the queue. PNG compression level 1: lossless and several times faster to
    encode than the default.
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
        png_compression: int = 1,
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
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self._params = [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
        self._seq = 0
        self._last_t: int | None = None
        self.written = 0
        self.dropped = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="recording-writer", daemon=True)
        self._thread.start()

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
        item = (seq, int(t_ns), image, _mat(T_base_tcp), _mat(T_cam_tool_true))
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
            self.dropped += 1
            return False
        self._seq, self._last_t = seq + 1, int(t_ns)
        return True

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            if self.error is not None:
                continue
            seq, t_ns, image, T_tcp, T_true = item
            try:
                name = f"frames/{seq:06d}.png"
                final = self.path / name
                tmp = final.with_name(f".{final.name}.tmp.png")
                if not cv2.imwrite(str(tmp), image, self._params):
                    raise OSError(f"cannot write {tmp}")
                os.replace(tmp, final)
                rec: dict[str, Any] = {"seq": seq, "t_ns": t_ns, "image": name}
                if T_tcp is not None:
                    rec["T_base_tcp"] = T_tcp
                if T_true is not None:
                    rec["T_cam_tool_true"] = T_true
                self._lines.write(json.dumps(rec, separators=(",", ":")) + "\n")
                self._lines.flush()
                self.written += 1
            except BaseException as e:  # reported through .error and close()
                self.error = e

    def close(self) -> None:
        """Write everything queued, then close; re-raises a write error."""
        if self._thread.is_alive():
            self._q.put(None)
            self._thread.join()
        if not self._lines.closed:
            self._lines.close()
        if self.error is not None:
            raise OSError(f"{self.path}: recording failed: {self.error}") from self.error

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
