"""For the serial tests: pseudo-terminal pairs (the driver opens the slave's name with
pyserial, as it would a /dev/ttyUSB*; the test reads and writes the master), and pose
messages of every kind as the daemon makes them."""

from __future__ import annotations

import contextlib
import os
import select
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from tracker.pipeline import PoseResult
from tracker.schema import Status, pose_message
from tracker.transforms import R_from_rotvec, make_T


@dataclass
class Pty:
    master: int
    slave: int
    name: str

    def read(self, timeout: float = 0.2) -> bytes:
        """What the driver wrote, waiting up to ``timeout`` s for the first bytes."""
        out = b""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            if not select.select([self.master], [], [], left if not out else 0.0)[0]:
                break
            out += os.read(self.master, 65536)
        return out

    def fill(self) -> int:
        """Fill the kernel's buffer towards the master (nobody reads it): bytes written."""
        os.set_blocking(self.slave, False)
        n = 0
        with contextlib.suppress(BlockingIOError):
            while True:
                n += os.write(self.slave, b"\x00" * 1024)
        return n

    def close(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


@contextlib.contextmanager
def pty_pair() -> Iterator[Pty]:
    m, s = os.openpty()
    p = Pty(m, s, os.ttyname(s))
    try:
        yield p
    finally:
        p.close()


RUN_ID = "3f9c0a7be21d4c58"


def message(status: Status, base: bool, seq: int = 7, rv=(0.3, -0.2, 0.9), t=(0.1, -0.05, 0.6)):
    """A tracker.pose/1 message as the daemon makes it, of every kind."""
    T_cam_tool = make_T(R_from_rotvec(rv), t)
    T_base_cam = make_T(R_from_rotvec([0.0, 3.0, 0.2]), [0.4, 0.2, 1.1])
    res = PoseResult(seq=seq, t_capture_ns=3_301_368_214_884 + seq, status=status)
    if status.chosen:
        res.T_cam_tool = T_cam_tool
        res.T_base_tool = T_base_cam @ T_cam_tool if base else None
        A = np.diag([1e-4, 2e-4, 3e-4, 1e-3, 2e-3, 3e-3]) + 1e-5
        res.covariance = A @ A.T
        res.quality = {"selected_by": "prior", "saturated": status == Status.DEGRADED}
        if status == Status.DEGRADED:
            res.quality["reason"] = "uncertain"
    elif status == Status.AMBIGUOUS:
        res.all_candidates = [T_cam_tool]
        res.quality = {"reason": "no_prior", "n_candidates": 2}
    else:
        res.quality = {"reason": "no_blob"}
    msg = pose_message(res, "cam", res.t_capture_ns + 2_345_678, RUN_ID)
    if status == Status.AMBIGUOUS:
        msg["candidates"] = [T_cam_tool.tolist()]
    return msg


KINDS = [(s, b) for s in Status for b in (True, False) if s.chosen or b]
