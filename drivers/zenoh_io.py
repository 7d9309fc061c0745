"""Zenoh transport for the tracker, both halves: session set-up, the daemon's publisher
(a :class:`drivers.protocols.PoseSink`) and the client that receives its poses.

Keys (``<p>`` the key prefix, default ``tracker``; ``<cam>`` the camera name; built by
:func:`tracker.schema.keys`): ``<p>/<cam>/pose`` (one ``tracker.pose/1`` JSON per frame,
congestion control DROP), ``<p>/<cam>/status`` (periodic JSON), liveliness token
``<p>/<cam>/alive``, queryables ``<p>/<cam>/pose/latest`` and ``<p>/<cam>/calibration``.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import replace

import zenoh

from drivers.protocols import RobotHealth, RobotState, SinkHealth
from tracker.schema import DEFAULT_ENDPOINT, DEFAULT_PREFIX, Pose, keys, robot_pose_from_message
from tracker.timing import DevicePoses, PoseAt, PoseHistory


class TrackerPublisher:
    """Everything the daemon puts on Zenoh for one camera: a :class:`PoseSink`."""

    name = "zenoh"

    def __init__(
        self,
        config: zenoh.Config,
        camera: str,
        calibration: dict,
        key_prefix: str = DEFAULT_PREFIX,
    ) -> None:
        self.session = zenoh.open(config)
        self.keys = keys(key_prefix, camera)
        json_enc = zenoh.Encoding.APPLICATION_JSON
        self._pose = self.session.declare_publisher(
            self.keys["pose"],
            encoding=json_enc,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._status = self.session.declare_publisher(self.keys["status"], encoding=json_enc)
        self._robot = self.session.declare_publisher(self.keys["robot"], encoding=json_enc)
        self._token = self.session.liveliness().declare_token(self.keys["alive"])
        self._latest: bytes | None = None
        self._lock = threading.Lock()
        self._calibration = json.dumps(calibration).encode()
        self._q_latest = self.session.declare_queryable(
            self.keys["latest"], self._on_latest, complete=True
        )
        self._q_calib = self.session.declare_queryable(
            self.keys["calibration"], self._on_calibration, complete=True
        )
        self._health = SinkHealth()

    def _on_latest(self, query: zenoh.Query) -> None:
        with self._lock:
            payload = self._latest
        if payload is None:
            query.reply_err(b'{"error": "no pose yet"}')
        else:
            # Reply on our own key, so a wildcard query can tell the cameras apart.
            query.reply(self.keys["latest"], payload, encoding=zenoh.Encoding.APPLICATION_JSON)

    def _on_calibration(self, query: zenoh.Query) -> None:
        query.reply(
            self.keys["calibration"], self._calibration, encoding=zenoh.Encoding.APPLICATION_JSON
        )

    def publish_pose(self, message: dict, payload: bytes) -> None:
        """Publish one pose (its JSON ``payload``; never blocks: DROP under congestion)."""
        with self._lock:
            self._latest = payload
        if self._put(self._pose, payload):
            self._health.published += 1

    def publish_status(self, status: dict) -> None:
        self._put(self._status, json.dumps(status).encode())

    def publish_robot(self, robot: dict) -> None:
        self._put(self._robot, json.dumps(robot).encode())

    def _put(self, publisher: zenoh.Publisher, payload: bytes) -> bool:
        """Put, counting a refusal as an error instead of raising; True if sent."""
        try:
            publisher.put(payload)
        except zenoh.ZError as e:
            self._health.errors += 1
            self._health.last_error = str(e)
            return False
        return True

    def health(self) -> SinkHealth:
        return self._health

    def has_subscribers(self) -> bool:
        return bool(self._pose.matching_status.matching)

    def close(self) -> None:
        ents = (self._q_latest, self._q_calib, self._token, self._robot, self._status, self._pose)
        for ent in ents:
            with contextlib.suppress(Exception):  # closing anyway
                ent.undeclare()
        self.session.close()


def session_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
) -> zenoh.Config:
    """A ``zenoh.Config``: peer/client/router mode, explicit endpoints, no multicast
    scouting unless asked (on one host, or across hosts through zenohd routers)."""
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
        connect: Sequence[str] = (DEFAULT_ENDPOINT,),
        mode: str = "peer",
        key_prefix: str = DEFAULT_PREFIX,
        multicast_scouting: bool = False,
    ) -> None:
        self.prefix = key_prefix
        self.session = zenoh.open(session_config(mode, (), connect, multicast_scouting))

    def latest(self, camera: str, timeout: float = 2.0) -> Pose | None:
        """The newest pose of ``camera`` (None if the daemon has none yet or no answer)."""
        for reply in self.session.get(keys(self.prefix, camera)["latest"], timeout=timeout):
            if reply.ok is not None:
                return Pose.from_message(json.loads(reply.ok.payload.to_bytes()))
        return None

    def calibration(self, camera: str, timeout: float = 2.0) -> dict | None:
        """The camera's intrinsics, extrinsics and marker as the daemon serves them."""
        for reply in self.session.get(keys(self.prefix, camera)["calibration"], timeout=timeout):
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
        for msg in self.messages(keys(self.prefix, camera)["pose"], timeout):
            try:
                pose = Pose.from_message(msg)
            except ValueError:
                continue
            yield pose

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> TrackerClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ZenohRobotLink:
    """A robot pose prior from Zenoh: ``tracker.robot_pose/1`` messages on ``key`` (any
    robot brand, a ROS bridge, a PLC), a :class:`drivers.protocols.RobotLink`.

    It shares the daemon's session (so it reaches whatever the daemon's endpoints
    reach). The sender's clock is mapped onto this host's by the least-delayed message;
    a pose older than ``max_age_s`` is never a prior. Malformed messages are counted and
    never used.
    """

    def __init__(self, session: zenoh.Session, key: str, max_age_s: float = 0.1) -> None:
        self.session = session
        self.key = key
        history = PoseHistory(
            capacity=2000, max_gap_ns=50_000_000, max_extrapolation_ns=5_000_000,
            max_age_ns=int(max_age_s * 1e9),
        )  # fmt: skip
        self._poses = DevicePoses(history, clock_window=2000)
        self._health = RobotHealth()
        self._lock = threading.Lock()
        self._sub = None

    def connect(self) -> None:
        if self._sub is None:
            self._sub = self.session.declare_subscriber(self.key, self._on_sample)
            with self._lock:
                self._health.connected = True

    def _on_sample(self, sample: zenoh.Sample) -> None:
        t_recv = time.monotonic_ns()
        try:
            t_s, T_base_tcp = robot_pose_from_message(json.loads(sample.payload.to_bytes()))
        except ValueError as e:  # JSON errors are ValueErrors too
            with self._lock:
                self._health.last_error = f"{self.key}: {e}"
            return
        with self._lock:
            self._poses.add(t_s, t_recv, T_base_tcp)
            self._health.states += 1

    def latest(self) -> RobotState | None:
        return None  # poses only: no modes come with them

    def pose_at(self, t_ns: int) -> PoseAt:
        with self._lock:
            return self._poses.at(t_ns)

    def health(self) -> RobotHealth:
        with self._lock:
            return replace(self._health, state_age_s=self._poses.age_s(time.monotonic_ns()))

    def close(self) -> None:
        if self._sub is not None:
            with contextlib.suppress(Exception):  # the session may be closing too
                self._sub.undeclare()
            self._sub = None
        with self._lock:
            self._health.connected = False
