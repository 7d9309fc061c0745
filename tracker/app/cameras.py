"""`tracker cameras`: the cameras connected to this machine, to fill in a config.

- V4L2 (``camera.driver = "opencv"``): every ``/dev/videoN``, asked through the V4L2
  ioctls (QUERYCAP, ENUM_FMT, ENUM_FRAMESIZES, ENUM_FRAMEINTERVALS; struct layouts of
  ``linux/videodev2.h``, checked against it): its name, whether it captures video (a UVC
  camera has a metadata node beside each video one), its pixel formats with their sizes
  and frame rates.
- OAK (``camera.driver = "depthai"``): ``dai.Device.getAllAvailableDevices()``; each one
  found is opened (booted: a few seconds) for its sensors and sockets, unless
  ``--no-open``.

No device of either kind is a line saying so, and exit 0.
"""

from __future__ import annotations

import fcntl
import glob
import json
import os
import re
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

VIDIOC_QUERYCAP = 0x80685600  # _IOR('V', 0, struct v4l2_capability): 104 bytes
VIDIOC_ENUM_FMT = 0xC0405602  # _IOWR('V', 2, struct v4l2_fmtdesc): 64 bytes
VIDIOC_ENUM_FRAMESIZES = 0xC02C564A  # _IOWR('V', 74, struct v4l2_frmsizeenum): 44 bytes
VIDIOC_ENUM_FRAMEINTERVALS = 0xC034564B  # _IOWR('V', 75, struct v4l2_frmivalenum): 52
V4L2_CAP_VIDEO_CAPTURE = 0x1
V4L2_CAP_META_CAPTURE = 0x800000
V4L2_CAP_DEVICE_CAPS = 0x80000000
V4L2_BUF_TYPE_VIDEO_CAPTURE = 1
V4L2_FRMSIZE_TYPE_DISCRETE = 1
V4L2_FRMIVAL_TYPE_DISCRETE = 1
#: Enumerations stop here even if a driver never says "no more" (a buggy one loops).
MAX_ENTRIES = 256

Ioctl = Callable[[int, int, bytearray], Any]


def _ioctl(fd: int, request: int, buf: bytearray) -> Any:
    return fcntl.ioctl(fd, request, buf, True)


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def _fourcc(code: int) -> str:
    return struct.pack("<I", code).decode("ascii", "replace").rstrip("\0 ")


def _enum(fd: int, ioctl: Ioctl, request: int, make: Callable[[int], bytearray]):
    """The buffers an enumerating ioctl filled, index 0, 1, … until it refuses (EINVAL)."""
    for i in range(MAX_ENTRIES):
        buf = make(i)
        try:
            ioctl(fd, request, buf)
        except OSError:
            return
        yield buf


def v4l2_device(path: str, ioctl: Ioctl = _ioctl, opener=os.open) -> dict:
    """What one ``/dev/videoN`` is: name, driver, bus, capture or not, and for a capture
    node its formats (fourcc, description, sizes with frame rates)."""
    out: dict[str, Any] = {"path": path}
    try:
        fd = opener(path, os.O_RDWR | os.O_NONBLOCK)
    except OSError as e:
        out["error"] = f"cannot open ({e.strerror or e.__class__.__name__})"
        return out
    try:
        cap = bytearray(104)
        try:
            ioctl(fd, VIDIOC_QUERYCAP, cap)
        except OSError as e:
            out["error"] = f"not a V4L2 device ({e.strerror or e.__class__.__name__})"
            return out
        caps, dev_caps = struct.unpack_from("<II", cap, 84)
        if caps & V4L2_CAP_DEVICE_CAPS:
            caps = dev_caps  # this node's own, not the whole device's
        out.update(driver=_text(cap[0:16]), card=_text(cap[16:48]), bus=_text(cap[48:80]))
        out["capture"] = bool(caps & V4L2_CAP_VIDEO_CAPTURE)
        out["metadata"] = bool(caps & V4L2_CAP_META_CAPTURE)
        if out["capture"]:
            out["formats"] = _formats(fd, ioctl)
    finally:
        os.close(fd)
    return out


def _formats(fd: int, ioctl: Ioctl) -> list[dict]:
    def fmtdesc(i: int) -> bytearray:
        return bytearray(struct.pack("<II", i, V4L2_BUF_TYPE_VIDEO_CAPTURE).ljust(64, b"\0"))

    formats = []
    for buf in _enum(fd, ioctl, VIDIOC_ENUM_FMT, fmtdesc):
        (pixfmt,) = struct.unpack_from("<I", buf, 44)
        formats.append(
            {
                "fourcc": _fourcc(pixfmt),
                "description": _text(buf[12:44]),
                "sizes": _sizes(fd, ioctl, pixfmt),
            }
        )
    return formats


def _sizes(fd: int, ioctl: Ioctl, pixfmt: int) -> list[dict]:
    def frmsize(i: int) -> bytearray:
        return bytearray(struct.pack("<II", i, pixfmt).ljust(44, b"\0"))

    sizes = []
    for buf in _enum(fd, ioctl, VIDIOC_ENUM_FRAMESIZES, frmsize):
        (kind,) = struct.unpack_from("<I", buf, 8)
        if kind == V4L2_FRMSIZE_TYPE_DISCRETE:
            w, h = struct.unpack_from("<II", buf, 12)
            sizes.append({"width": w, "height": h, "fps": _rates(fd, ioctl, pixfmt, w, h)})
        else:  # continuous or stepwise: one entry says it all
            min_w, max_w, _, min_h, max_h, _ = struct.unpack_from("<6I", buf, 12)
            sizes.append({"width": [min_w, max_w], "height": [min_h, max_h], "fps": []})
            break
    return sizes


def _rates(fd: int, ioctl: Ioctl, pixfmt: int, w: int, h: int) -> list[float]:
    def frmival(i: int) -> bytearray:
        return bytearray(struct.pack("<IIII", i, pixfmt, w, h).ljust(52, b"\0"))

    rates = []
    for buf in _enum(fd, ioctl, VIDIOC_ENUM_FRAMEINTERVALS, frmival):
        (kind,) = struct.unpack_from("<I", buf, 16)
        if kind != V4L2_FRMIVAL_TYPE_DISCRETE:
            break
        num, den = struct.unpack_from("<II", buf, 20)
        if num:
            rates.append(round(den / num, 3))
    return sorted(set(rates), reverse=True)


def v4l2_devices(pattern: str = "/dev/video*", ioctl: Ioctl = _ioctl, opener=os.open) -> list:
    """Every V4L2 node matching ``pattern``, in number order."""

    def number(p: str) -> tuple[int, str]:
        m = re.search(r"(\d+)$", p)
        return (int(m.group(1)) if m else 1 << 30, p)

    return [v4l2_device(p, ioctl, opener) for p in sorted(glob.glob(pattern), key=number)]


def oak_devices(open_devices: bool = True) -> dict:
    """The OAK devices DepthAI finds: id, name, state, protocol, platform, and (opened)
    the product and each socket's sensor, size and kinds (COLOR, MONO)."""
    from drivers.depthai_camera import load_depthai
    from drivers.protocols import CameraError

    try:
        dai = load_depthai()
    except CameraError as e:
        return {"error": str(e).removeprefix("depthai: "), "devices": []}
    out: dict[str, Any] = {"depthai": dai.__version__, "devices": []}
    for info in dai.Device.getAllAvailableDevices():
        dev: dict[str, Any] = {
            "id": info.getDeviceId(),
            "name": info.name,
            "state": info.state.name,
            "protocol": info.protocol.name,
            "platform": info.platform.name,
        }
        if open_devices:
            try:
                with dai.Device(info) as d:
                    dev["product"] = d.getProductName()
                    dev["sockets"] = [
                        {
                            "socket": f.socket.name,
                            "sensor": f.sensorName,
                            "width": f.width,
                            "height": f.height,
                            "types": [t.name for t in f.supportedTypes],
                        }
                        for f in d.getConnectedCameraFeatures()
                    ]
            except RuntimeError as e:
                dev["error"] = f"cannot open: {str(e).strip().splitlines()[0]}"
        out["devices"].append(dev)
    return out


def _size_text(s: dict) -> str:
    if isinstance(s["width"], list):
        return f"{s['width'][0]}–{s['width'][1]}×{s['height'][0]}–{s['height'][1]}"
    fps = "/".join(f"{r:g}" for r in s["fps"])
    return f"{s['width']}×{s['height']}" + (f" @{fps}" if fps else "")


def report(v4l2: list[dict], oak: dict) -> str:
    """The listing as text, one device per line and its details indented."""
    lines = []
    if not v4l2:
        lines.append("V4L2: no cameras (no /dev/video* on this machine)")
    else:
        lines.append('V4L2 (camera.driver = "opencv", camera.opencv.device = N of /dev/videoN):')
    for d in v4l2:
        head = f"  {d['path']}"
        if "error" in d:
            lines.append(f"{head}: {d['error']}")
            continue
        head += f'  "{d["card"]}" ({d["driver"]}, {d["bus"]})'
        if not d["capture"]:
            kind = "metadata" if d["metadata"] else "no video capture"
            lines.append(f"{head}: not a camera node ({kind})")
            continue
        lines.append(head)
        for f in d["formats"]:
            sizes = ", ".join(map(_size_text, f["sizes"])) or "no sizes listed"
            lines.append(f"    {f['fourcc']:<4}  {f['description']}: {sizes}")
    devices = oak.get("devices", [])
    if "error" in oak:
        lines.append(f"OAK: {oak['error']}")
    elif not devices:
        lines.append(f"OAK: no devices found (DepthAI {oak['depthai']})")
    else:
        lines.append(f'OAK (camera.driver = "depthai"; DepthAI {oak["depthai"]}):')
    for d in devices:
        name = f" {d['name']}" if d["name"] and d["name"] != d["id"] else ""
        product = f" {d['product']}" if d.get("product") else ""
        lines.append(f"  {d['id']}{name}{product} ({d['protocol']}, {d['platform']}, {d['state']})")
        if "error" in d:
            lines.append(f"    {d['error']}")
        for s in d.get("sockets", []):
            kinds = ", ".join(t.lower() for t in s["types"])
            lines.append(f"    {s['socket']}  {s['sensor']}  {s['width']}×{s['height']}  {kinds}")
    return "\n".join(lines)


def main(as_json: bool = False, open_devices: bool = True) -> int:
    """Print what is connected; 0 whether or not anything is."""
    v4l2 = v4l2_devices()
    for d in v4l2:  # the kernel's name for it, when the node is there but unreadable
        name = Path("/sys/class/video4linux") / Path(d["path"]).name / "name"
        if "error" in d and name.is_file():
            d["error"] += f' ("{name.read_text().strip()}")'
    oak = oak_devices(open_devices)
    if as_json:
        print(json.dumps({"v4l2": v4l2, "oak": oak}, indent=2))
    else:
        print(report(v4l2, oak))
    return 0
