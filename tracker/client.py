"""The client side: receive the tracker's poses in your own robot program.

::

    from tracker.client import TrackerClient
    with TrackerClient(connect=["tcp/127.0.0.1:7447"]) as c:
        print(c.latest("demo"))            # one query: the newest pose
        for pose in c.poses("demo"):        # a stream of Pose, as they come
            if pose.ok:
                print(pose.position, pose.quaternion_xyzw)

Needs the ``zenoh`` extra (eclipse-zenoh). Poses are ``tracker.pose/1`` messages
(see :mod:`tracker.schema`) parsed into :class:`Pose`.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tracker.schema import SCHEMA, validate

if TYPE_CHECKING:
    import zenoh


@dataclass(frozen=True)
class Pose:
    """One ``tracker.pose/1`` message, matrices as arrays (see :mod:`tracker.schema`)."""

    camera: str
    seq: int
    t_capture_ns: int
    t_publish_ns: int
    status: str
    T_cam_tool: np.ndarray | None
    T_base_tool: np.ndarray | None
    position: np.ndarray | None
    quaternion_xyzw: np.ndarray | None
    candidates: list[np.ndarray]
    quality: dict
    raw: dict

    @property
    def ok(self) -> bool:
        """A pose was chosen (status ok or degraded)."""
        return self.T_cam_tool is not None

    @classmethod
    def from_message(cls, msg: dict) -> Pose:
        """Parse a message dict; ValueError if it is not ``tracker.pose/1``."""
        if msg.get("schema") != SCHEMA:
            raise ValueError(f"not a {SCHEMA} message: schema {msg.get('schema')!r}")

        def arr(v):
            return None if v is None else np.array(v, dtype=np.float64)

        return cls(
            camera=msg["camera"], seq=msg["seq"], t_capture_ns=msg["t_capture_ns"],
            t_publish_ns=msg["t_publish_ns"], status=msg["status"],
            T_cam_tool=arr(msg.get("T_cam_tool")), T_base_tool=arr(msg.get("T_base_tool")),
            position=arr(msg.get("position")), quaternion_xyzw=arr(msg.get("quaternion_xyzw")),
            candidates=[np.array(c) for c in msg.get("candidates", [])],
            quality=msg.get("quality", {}), raw=msg,
        )  # fmt: skip


def session_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
) -> zenoh.Config:
    """A ``zenoh.Config``: peer/client/router mode, explicit endpoints, no multicast
    scouting unless asked (on one host, or across hosts through zenohd routers)."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return c


class TrackerClient:
    """A Zenoh session (peer by default) connected to a tracker daemon."""

    def __init__(
        self,
        connect: Sequence[str] = ("tcp/127.0.0.1:7447",),
        mode: str = "peer",
        key_prefix: str = "tracker",
        multicast_scouting: bool = False,
    ) -> None:
        import zenoh

        self.prefix = key_prefix
        self.session = zenoh.open(session_config(mode, (), connect, multicast_scouting))

    def latest(self, camera: str, timeout: float = 2.0) -> Pose | None:
        """The newest pose of ``camera`` (None if the daemon has none yet or no answer)."""
        for reply in self.session.get(f"{self.prefix}/{camera}/pose/latest", timeout=timeout):
            if reply.ok is not None:
                return Pose.from_message(json.loads(reply.ok.payload.to_bytes()))
        return None

    def calibration(self, camera: str, timeout: float = 2.0) -> dict | None:
        """The camera's intrinsics, extrinsics and marker as the daemon serves them."""
        for reply in self.session.get(f"{self.prefix}/{camera}/calibration", timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        return None

    def messages(
        self, key: str, timeout: float | None = None, backlog: int = 1000
    ) -> Iterator[dict]:
        """Raw JSON messages on a key expression (e.g. ``tracker/*/pose``), in order; a
        consumer more than ``backlog`` behind loses the oldest, never the newest."""
        buf: deque = deque(maxlen=backlog)
        cond = threading.Condition()

        def on_sample(sample) -> None:
            try:
                msg = json.loads(sample.payload.to_bytes())
            except ValueError:
                return  # not JSON: not ours
            with cond:
                buf.append(msg)
                cond.notify()

        sub = self.session.declare_subscriber(key, on_sample)
        try:
            while True:
                with cond:
                    if not buf and not cond.wait_for(lambda: bool(buf), timeout):
                        return
                    msg = buf.popleft()
                yield msg
        finally:
            sub.undeclare()

    def poses(self, camera: str = "*", timeout: float | None = None) -> Iterator[Pose]:
        """Poses of ``camera`` (or all cameras) as they arrive; stops after ``timeout``
        seconds without one (None: never). Messages that are not ``tracker.pose/1`` are
        skipped."""
        for msg in self.messages(f"{self.prefix}/{camera}/pose", timeout):
            if isinstance(msg, dict) and not validate(msg):
                yield Pose.from_message(msg)

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> TrackerClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
