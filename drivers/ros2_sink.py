"""ROS 2 as a pose sink: the pose and its transforms as rmw_zenoh topics, without ROS.

A ROS 2 node on rmw_zenoh (Jazzy from 0.2.5, Kilted, Lyrical, Rolling) sees this sink as
one more node (``tracker_<camera>`` by default) publishing

- the tool's pose on ``<pose_topic>``: ``geometry_msgs/msg/PoseWithCovarianceStamped``
  (``pose_type = "pose"``: ``PoseStamped``), in the base frame when the extrinsics are
  known, else in the camera's (``header.frame_id`` says which);
- ``tf2_msgs/msg/TFMessage`` on ``/tf``: base (or camera) → tool, one per pose;
- ``/tf_static``: base → camera, once, transient-local (a late subscriber still gets it:
  an advanced publisher with a cache of 1 and publisher detection, as rmw_zenoh does).

Each sample is what rmw_zenoh itself would put: the key with the type's RIHS01 hash
(computed at start from rosbags' message definitions), little-endian CDR with its 4-byte
header (rosbags' serde), and the 33-byte attachment (sequence number, publication time,
publisher GID; :mod:`tracker.ros2`). Liveliness tokens for the node and each publisher
make ``ros2 topic list`` and RViz find the topics; they go when the sink closes (or its
process dies: the router drops a closed session's tokens).

A frame without a pose (``lost``, ``ambiguous``) publishes nothing here: ROS's pose
messages cannot say "no pose" (``skipped`` counts them). Stamps: ``header.stamp`` is the
frame's capture time moved from the host's monotonic clock onto its wall clock by the
offset read at publication (:func:`tracker.ros2.unix_ns`); right as far as NTP/PTP
keep this host's clock with the ROS host's.

The frame path only appends the message to a short queue (a lock, an append, a notify);
a writer thread encodes and puts. When it falls behind the oldest waiting pose goes,
counted in ``dropped``. Puts are congestion-control DROP (a slow network loses samples,
it never stalls the writer). With no router up yet (client mode) the sink starts anyway:
its writer opens the session once the router answers (retrying every 0.25 s doubling to
2 s), counting the poses before that in ``offline``; ``ready`` and ``routers`` in
:meth:`status` say where it is.
"""

from __future__ import annotations

import contextlib
import logging
import re
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

from drivers.protocols import SinkHealth
from tracker.ros2 import (
    HUMBLE_HASH,
    MESSAGE_TYPES,
    POSE_STAMPED,
    POSE_WITH_COVARIANCE_STAMPED,
    TF_MESSAGE,
    TF_QOS,
    TF_STATIC_QOS,
    Durability,
    Node,
    PoseFields,
    Qos,
    Reliability,
    Ros2Settings,
    attachment,
    dds_type_name,
    distro_problem,
    entity_gid,
    fully_qualified,
    parse_endpoint_token,
    pose_fields,
    ros_time,
    topic_key,
    transform_parts,
    unix_ns,
)

log = logging.getLogger("drivers.ros2")

#: rosbags' store of each distro's message definitions (the three types are the same in
#: all of them, so are their hashes; the test pins them).
STORES = {
    "jazzy": Stores.ROS2_JAZZY,
    "kilted": Stores.ROS2_KILTED,
    "lyrical": Stores.ROS2_LYRICAL,
    "rolling": Stores.LATEST,
}
#: Poses waiting for the writer before the oldest is dropped.
QUEUE = 8
#: Retry opening a session whose router did not answer: first wait and cap (s).
OPEN_BACKOFF_S = (0.25, 2.0)
#: How often rmw_zenoh's reliable transient-local publishers send their sporadic
#: heartbeat (s), so a subscriber can recover a missed /tf_static sample.
HEARTBEAT_S = 0.5


@dataclass
class Ros2SinkHealth(SinkHealth):
    """:class:`SinkHealth` (``published``: pose samples put) and the ROS side: ``tf``
    (``/tf`` samples put), ``skipped`` (frames without a pose), ``no_covariance`` (poses
    not put as PoseWithCovarianceStamped because the tracker knows no covariance for
    them; their ``/tf`` is put), ``dropped`` (poses the writer was too far behind for),
    ``offline`` (poses before the session opened: no router answered yet)."""

    tf: int = 0
    skipped: int = 0
    no_covariance: int = 0
    dropped: int = 0
    offline: int = 0


class Ros2Codec:
    """The messages as rmw_zenoh carries them: CDR through rosbags' serde, the type hashes
    from its definitions of ``distro`` (no ROS, no network)."""

    def __init__(self, distro: str = "jazzy") -> None:
        if (p := distro_problem(distro)) is not None:
            raise ValueError(p)
        self.store = get_typestore(STORES[distro])
        #: RIHS01 hash of each published type, computed from the definitions.
        self.hashes = {t: self.store.hash_rihs01(t) for t in MESSAGE_TYPES}
        t = self.store.types
        self._Time, self._Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        self._Point, self._Quat = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"]
        self._Vec, self._Pose = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Pose"]
        self._PoseCov = t["geometry_msgs/msg/PoseWithCovariance"]
        self._Transform = t["geometry_msgs/msg/Transform"]
        self._TS = t["geometry_msgs/msg/TransformStamped"]
        self._types = {name: t[name] for name in MESSAGE_TYPES}

    def _header(self, t_unix_ns: int, frame_id: str):
        sec, nanosec = ros_time(t_unix_ns)
        return self._Header(stamp=self._Time(sec=sec, nanosec=nanosec), frame_id=frame_id)

    def pose(
        self,
        msgtype: str,
        t_unix_ns: int,
        frame_id: str,
        position: Sequence[float],
        quaternion_xyzw: Sequence[float],
        covariance: Sequence[float] | None = None,
    ) -> bytes:
        """A ``PoseStamped`` or ``PoseWithCovarianceStamped`` (``covariance`` (36,), m² and
        rad², ROS order; required for the latter) as CDR bytes."""
        x, y, z = position
        qx, qy, qz, qw = quaternion_xyzw
        pose = self._Pose(position=self._Point(x=x, y=y, z=z),
                          orientation=self._Quat(x=qx, y=qy, z=qz, w=qw))  # fmt: skip
        header = self._header(t_unix_ns, frame_id)
        if msgtype == POSE_STAMPED:
            msg = self._types[POSE_STAMPED](header=header, pose=pose)
        elif msgtype == POSE_WITH_COVARIANCE_STAMPED:
            if covariance is None:  # zeros would read as certainty to a filter (an EKF)
                raise ValueError("a PoseWithCovarianceStamped needs a covariance")
            cov = np.asarray(covariance, np.float64)
            msg = self._types[msgtype](header=header, pose=self._PoseCov(pose=pose, covariance=cov))
        else:
            raise ValueError(f"not a pose type: {msgtype}")
        return bytes(self.store.serialize_cdr(msg, msgtype))

    def tf(self, transforms: Sequence[tuple[int, str, str, np.ndarray]]) -> bytes:
        """A ``TFMessage`` of ``(t_unix_ns, parent, child, T_parent_child (4, 4))`` as CDR."""
        items = []
        for t_unix_ns, parent, child, T in transforms:
            (x, y, z), (qx, qy, qz, qw) = transform_parts(T)
            tr = self._Transform(translation=self._Vec(x=x, y=y, z=z),
                                 rotation=self._Quat(x=qx, y=qy, z=qz, w=qw))  # fmt: skip
            items.append(self._TS(header=self._header(t_unix_ns, parent), child_frame_id=child,
                                  transform=tr))  # fmt: skip
        return bytes(
            self.store.serialize_cdr(self._types[TF_MESSAGE](transforms=items), TF_MESSAGE)
        )

    def decode(self, data: bytes, msgtype: str):
        """CDR bytes as rosbags' message object (what a ROS subscriber would get)."""
        return self.store.deserialize_cdr(data, msgtype)


def _short_error(e: Exception) -> str:
    """Zenoh's message without its build's source path."""
    return re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", str(e)).strip()


class _Endpoint:
    """One ROS publisher: its key, Zenoh publisher, token, GID and sequence counter."""

    def __init__(self, session, node: Node, entity_id: int, topic: str, msgtype: str,
                 type_hash: str, qos: Qos) -> None:  # fmt: skip
        self.topic, self.msgtype = topic, msgtype
        self.key = topic_key(node.domain_id, topic, msgtype, type_hash)
        self.token_key = node.publisher_token(entity_id, topic, msgtype, type_hash, qos)
        self.gid = entity_gid(self.token_key)
        self.seq = 0
        reliability = (zenoh.Reliability.RELIABLE if qos.reliability == Reliability.RELIABLE
                       else zenoh.Reliability.BEST_EFFORT)  # fmt: skip
        opts = {"congestion_control": zenoh.CongestionControl.DROP, "reliability": reliability}
        if qos.durability == Durability.TRANSIENT_LOCAL:
            # rmw_zenoh's transient-local publisher: a cache of `depth` late joiners query,
            # found through publisher detection, with heartbeats for recovery.
            self.pub = zenoh.ext.declare_advanced_publisher(
                session, self.key, **opts, cache=zenoh.ext.CacheConfig(qos.depth),
                publisher_detection=True,
                sample_miss_detection=zenoh.ext.MissDetectionConfig(
                    heartbeat=None, sporadic_heartbeat=HEARTBEAT_S),
            )  # fmt: skip
        else:
            self.pub = session.declare_publisher(self.key, **opts)  # batched, as rmw_zenoh
        self.token = session.liveliness().declare_token(self.token_key)

    def put(self, payload: bytes) -> None:
        self.seq += 1
        self.pub.put(payload, attachment=attachment(self.seq, time.time_ns(), self.gid))

    def undeclare(self) -> None:
        for ent in (self.token, self.pub):
            with contextlib.suppress(Exception):  # closing anyway
                ent.undeclare()


class Ros2Sink:
    """A :class:`drivers.protocols.PoseSink` that publishes to ROS 2 over rmw_zenoh.

    ``config``: its own Zenoh session (client mode to the ROS host's ``rmw_zenohd`` on
    ``tcp/<host>:7447``, or a peer); ``T_base_cam`` (4, 4), m: the camera in the base
    frame, for ``/tf_static`` (None: not published)."""

    name = "ros2"

    def __init__(
        self, config: zenoh.Config, settings: Ros2Settings, T_base_cam: np.ndarray | None = None
    ) -> None:
        self.settings = s = settings
        self.codec = Ros2Codec(s.distro)
        self._config, self._T_base_cam = config, T_base_cam
        self._health = Ros2SinkHealth()
        self._cond = threading.Condition()
        self._queue: deque[dict] = deque()
        self._closed = False
        self._endpoints: list[_Endpoint] = []
        self._node_token = None
        self.node: Node | None = None
        # The ROS graph's subscribers of our topics (token → why it cannot match, or None).
        self._graph_lock = threading.Lock()
        self._subscribers: dict[str, str | None] = {}
        self._graph = None
        #: The Zenoh session once open (None while no router answers yet).
        self.session: zenoh.Session | None = None
        try:
            self._open()
        except zenoh.ZError as e:
            # A client whose router is not up yet: the writer opens it once it answers.
            # Anything else (a listen endpoint in use) is the caller's to report.
            if "Unable to connect" not in str(e):
                raise
            self._health.last_error = f"no router yet: {_short_error(e)}"
        self._thread = threading.Thread(target=self._run, name="ros2-sink", daemon=True)
        self._thread.start()

    @property
    def ready(self) -> bool:
        """The session is open and the publishers and tokens are declared."""
        return self.session is not None

    def _open(self) -> None:
        session = zenoh.open(self._config)
        try:
            self._declare(session, self._T_base_cam)
        except BaseException:
            self._undeclare()
            session.close()
            raise
        with self._cond:
            if self._closed:
                # close() gave up waiting while this was opening: it must not leave a
                # node that looks alive in the ROS graph after the sink has closed.
                self._undeclare()
                session.close()
                return
            self.session = session

    def _declare(self, session: zenoh.Session, T_base_cam: np.ndarray | None) -> None:
        s, h = self.settings, self.codec.hashes
        self.node = Node(s.domain_id, str(session.info.zid()), 0, s.namespace, s.node_name)
        self._node_token = session.liveliness().declare_token(self.node.token())
        fq = fully_qualified(s.namespace, s.pose_topic)

        def endpoint(topic: str, msgtype: str, qos: Qos) -> _Endpoint:
            ep = _Endpoint(session, self.node, len(self._endpoints) + 1, topic, msgtype,
                           h[msgtype], qos)  # fmt: skip
            self._endpoints.append(ep)
            return ep

        self.pose_endpoint = endpoint(fq, s.pose_type, s.pose_qos)
        self.tf_endpoint = endpoint("/tf", TF_MESSAGE, TF_QOS) if s.tf else None
        self.tf_static_endpoint = None
        if s.tf_static and T_base_cam is not None:
            self.tf_static_endpoint = endpoint("/tf_static", TF_MESSAGE, TF_STATIC_QOS)
            payload = self.codec.tf([(time.time_ns(), s.base_frame, s.camera_frame, T_base_cam)])
            self.tf_static_endpoint.put(payload)
        # Which ROS subscribers there are, and whether their type (and hash) is ours: a
        # mismatch means silence on their side, so it is said once, here.
        self._ours = {ep.topic: (dds_type_name(ep.msgtype), h[ep.msgtype])
                      for ep in self._endpoints}  # fmt: skip
        self._graph = session.liveliness().declare_subscriber(
            f"@ros2_lv/{int(s.domain_id)}/**", self._on_token, history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        """A Zenoh callback: a ROS endpoint's token came (PUT) or went (DELETE)."""
        key = str(sample.key_expr)
        t = parse_endpoint_token(key)
        if t is None or t.kind != "MS" or t.topic not in self._ours:
            return
        if sample.kind == zenoh.SampleKind.DELETE:
            with self._graph_lock:
                self._subscribers.pop(key, None)
            return
        type_name, type_hash = self._ours[t.topic]
        why = None
        if (t.type_name, t.type_hash) != (type_name, type_hash):
            why = (f"a ROS subscriber of {t.topic} wants {t.type_name} {t.type_hash[:15]}, this "
                   f"sink publishes {type_name} {type_hash[:15]}: it will get nothing")  # fmt: skip
            if t.type_hash == HUMBLE_HASH:
                why += " (a Humble node: unsupported)"
        with self._graph_lock:
            new = key not in self._subscribers
            self._subscribers[key] = why
        if why is not None and new:
            log.warning("ros2 subscriber cannot match", extra={"fields": {"why": why}})

    # ------------------------------------------------------------------ frame path

    def publish_pose(self, message: dict, payload: bytes) -> None:
        """Hand ``message`` to the writer; never blocks (the JSON ``payload`` is unused).
        Before the session is open the pose is only counted (``offline``)."""
        if self.session is None:
            self._health.offline += 1
            return
        with self._cond:
            if len(self._queue) >= QUEUE:
                self._queue.popleft()
                self._health.dropped += 1
            self._queue.append(message)
            self._cond.notify()

    def publish_status(self, status: dict) -> None:
        """Nothing: ROS gets poses and transforms only (the status is on Zenoh)."""

    def publish_robot(self, robot: dict) -> None:
        """Nothing: ROS has the robot's state from its own driver."""

    def health(self) -> Ros2SinkHealth:
        return self._health

    def status(self) -> dict:
        """The counters for the daemon's status message."""
        h, session = self._health, self.session
        routers = 0
        if session is not None:
            with contextlib.suppress(zenoh.ZError):  # closing
                routers = len(list(session.info.routers_zid()))
        topic = fully_qualified(self.settings.namespace, self.settings.pose_topic)
        with self._graph_lock:
            subs = list(self._subscribers.values())
        return {"topic": topic, "ready": session is not None, "routers": routers,
                "subscribers": sum(w is None for w in subs),
                "mismatched": sorted({w for w in subs if w is not None}),
                "published": h.published, "tf": h.tf, "skipped": h.skipped,
                "no_covariance": h.no_covariance,
                "dropped": h.dropped, "offline": h.offline, "errors": h.errors,
                "last_error": h.last_error}  # fmt: skip

    def topic_keys(self) -> dict[str, str]:
        """Each publisher's topic → its Zenoh key."""
        return {ep.topic: ep.key for ep in self._endpoints}

    def tokens(self) -> list[str]:
        """The liveliness tokens held: the node's, then each publisher's (none before the
        session opened)."""
        if self.node is None:
            return []
        return [self.node.token(), *(ep.token_key for ep in self._endpoints)]

    def close(self) -> None:
        """Stop the writer, withdraw the tokens, undeclare, close the session; idempotent."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout=2.0)
        self._undeclare()
        if self.session is not None and not self.session.is_closed():
            self.session.close()

    def _undeclare(self) -> None:
        graph, self._graph = self._graph, None
        if graph is not None:
            with contextlib.suppress(Exception):
                graph.undeclare()
        token, self._node_token = self._node_token, None
        for ep in self._endpoints:
            ep.undeclare()
        self._endpoints = []
        if token is not None:
            with contextlib.suppress(Exception):
                token.undeclare()

    # ------------------------------------------------------------------ writer

    def _run(self) -> None:
        backoff = OPEN_BACKOFF_S[0]
        while self.session is None:
            with self._cond:
                if not self._closed:
                    self._cond.wait(backoff)  # only close() notifies before the session is up
                if self._closed:
                    return
            try:
                self._open()
                if self.session is None:  # closed while opening
                    return
            except zenoh.ZError as e:
                self._health.last_error = f"no router yet: {_short_error(e)}"
                backoff = min(2 * backoff, OPEN_BACKOFF_S[1])
        self._health.last_error = None
        log.info("ros2 sink ready", extra={"fields": {"topic": self.status()["topic"]}})
        while True:
            with self._cond:
                while not self._queue and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                message = self._queue.popleft()
            try:
                self._send(message)
            except Exception as e:  # zenoh.ZError, a bad number: never the end of the writer
                self._health.errors += 1
                self._health.last_error = repr(e)

    def _send(self, message: dict) -> None:
        f = pose_fields(message)
        if f is None:
            self._health.skipped += 1
            return
        s = self.settings
        t_ns = unix_ns(f.t_capture_ns, time.monotonic_ns(), time.time_ns())
        frame_id = s.base_frame if f.frame == "base" else s.camera_frame
        if f.covariance is None and s.pose_type == POSE_WITH_COVARIANCE_STAMPED:
            # A direction nothing measures: no number says that honestly in this type
            # (zeros would be certainty), so no pose message; its /tf still goes.
            self._health.no_covariance += 1
        else:
            self.pose_endpoint.put(self._pose_cdr(f, t_ns, frame_id))
            self._health.published += 1
        if self.tf_endpoint is not None:
            key = "T_base_tool" if f.frame == "base" else "T_cam_tool"
            T = np.asarray(message[key], dtype=np.float64)
            self.tf_endpoint.put(self.codec.tf([(t_ns, frame_id, s.tool_frame, T)]))
            self._health.tf += 1

    def _pose_cdr(self, f: PoseFields, t_ns: int, frame_id: str) -> bytes:
        return self.codec.pose(self.settings.pose_type, t_ns, frame_id, f.position,
                               f.quaternion_xyzw, f.covariance)  # fmt: skip
