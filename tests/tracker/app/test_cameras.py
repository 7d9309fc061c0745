"""`tracker cameras`: none of either kind here (the real command), and the V4L2 ioctl
answers of a camera decoded (a fake ioctl filling the kernel's structs)."""

from __future__ import annotations

import os
import struct
from typing import ClassVar

from helpers import run_cli

from tracker.app import cameras as c


def test_the_command_says_there_are_none_and_exits_0():
    p = run_cli("cameras", timeout=60)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert lines[0] == "V4L2: no cameras (no /dev/video* on this machine)", lines
    assert lines[1].startswith("OAK: no devices found (DepthAI 3."), lines
    assert p.stderr == ""  # DepthAI's USB warning is silenced
    p = run_cli("cameras", "--json", timeout=60)
    assert p.returncode == 0 and '"devices": []' in p.stdout and '"v4l2": []' in p.stdout


class FakeUVC:
    """The ioctls of a UVC webcam's two nodes: video0 captures (MJPG 1280×720 @60/30,
    640×480 @30; YUYV stepwise), video1 is its metadata node."""

    FORMATS = ((b"MJPG", b"Motion-JPEG"), (b"YUYV", b"YUYV 4:2:2"))
    SIZES: ClassVar = {b"MJPG": [(1280, 720), (640, 480)]}
    RATES: ClassVar = {(1280, 720): [(1, 60), (1, 30)], (640, 480): [(1, 30)]}

    def __init__(self) -> None:
        self.fds = {}

    def open(self, path, flags):
        fd = 100 + len(self.fds)
        self.fds[fd] = path
        return fd

    def ioctl(self, fd, request, buf):
        meta = self.fds[fd].endswith("1")
        if request == c.VIDIOC_QUERYCAP:
            buf[0:8], buf[16:28], buf[48:62] = b"uvcvideo", b"HD Webcam C9", b"usb-0000:00:14"
            node = c.V4L2_CAP_META_CAPTURE if meta else c.V4L2_CAP_VIDEO_CAPTURE
            all_caps = c.V4L2_CAP_VIDEO_CAPTURE | c.V4L2_CAP_META_CAPTURE
            struct.pack_into("<II", buf, 84, all_caps | c.V4L2_CAP_DEVICE_CAPS, node)
            return 0
        if request == c.VIDIOC_ENUM_FMT:
            i, kind = struct.unpack_from("<II", buf, 0)
            if kind != c.V4L2_BUF_TYPE_VIDEO_CAPTURE or i >= len(self.FORMATS):
                raise OSError(22, "Invalid argument")
            code, desc = self.FORMATS[i]
            buf[12 : 12 + len(desc)] = desc
            buf[44:48] = code
            return 0
        if request == c.VIDIOC_ENUM_FRAMESIZES:
            i, code = struct.unpack_from("<II", buf, 0)
            fourcc = struct.pack("<I", code)
            if fourcc == b"YUYV" and i == 0:  # stepwise: min/max/step of each side
                struct.pack_into("<I6I", buf, 8, 3, 160, 1920, 16, 120, 1080, 8)
                return 0
            sizes = self.SIZES.get(fourcc, [])
            if i >= len(sizes):
                raise OSError(22, "Invalid argument")
            struct.pack_into("<III", buf, 8, c.V4L2_FRMSIZE_TYPE_DISCRETE, *sizes[i])
            return 0
        if request == c.VIDIOC_ENUM_FRAMEINTERVALS:
            i, _, w, h = struct.unpack_from("<IIII", buf, 0)
            rates = self.RATES[w, h]
            if i >= len(rates):
                raise OSError(22, "Invalid argument")
            struct.pack_into("<III", buf, 16, c.V4L2_FRMIVAL_TYPE_DISCRETE, *rates[i])
            return 0
        raise OSError(25, "Inappropriate ioctl for device")


def test_a_uvc_camera_is_decoded_from_its_ioctls(monkeypatch):
    uvc = FakeUVC()
    monkeypatch.setattr(os, "close", lambda fd: None)
    video, meta = (c.v4l2_device(p, uvc.ioctl, uvc.open) for p in ("/dev/video0", "/dev/video1"))
    assert video["card"] == "HD Webcam C9" and video["driver"] == "uvcvideo"
    assert video["capture"] and not meta["capture"] and meta["metadata"]
    mjpg, yuyv = video["formats"]
    assert (mjpg["fourcc"], mjpg["description"]) == ("MJPG", "Motion-JPEG")
    assert mjpg["sizes"] == [
        {"width": 1280, "height": 720, "fps": [60.0, 30.0]},
        {"width": 640, "height": 480, "fps": [30.0]},
    ]
    assert yuyv["sizes"] == [{"width": [160, 1920], "height": [120, 1080], "fps": []}]
    oak = {"depthai": "3.12.0", "devices": [{
        "id": "14442C10D13EABCE00", "name": "1.1", "state": "X_LINK_UNBOOTED",
        "protocol": "X_LINK_USB_VSC", "platform": "X_LINK_MYRIAD_X", "product": "OAK-D",
        "sockets": [{"socket": "CAM_B", "sensor": "OV9282", "width": 1280, "height": 800,
                     "types": ["MONO"]}],
    }]}  # fmt: skip
    text = c.report([video, meta], oak)
    assert "/dev/video0" in text and "MJPG  Motion-JPEG: 1280×720 @60/30, 640×480 @30" in text
    assert "YUYV  YUYV 4:2:2: 160–1920×120–1080" in text
    assert "/dev/video1" in text and "not a camera node (metadata)" in text
    assert "14442C10D13EABCE00 1.1 OAK-D" in text and "CAM_B  OV9282  1280×800  mono" in text


def test_a_node_that_is_not_v4l2_says_so(tmp_path):
    (tmp_path / "video3").write_bytes(b"")  # a plain file: the real ioctl refuses it
    (d,) = c.v4l2_devices(str(tmp_path / "video*"))
    assert d["path"].endswith("video3") and d["error"].startswith("not a V4L2 device")
    assert c.v4l2_devices(str(tmp_path / "nothing*")) == []
