"""ROS 2 over rmw_zenoh, the wire conventions only: names, key expressions, liveliness
tokens, the QoS chunk, the 33-byte attachment, stamps, and what of a ``tracker.pose/1``
message goes into a pose and a transform. Pure: no Zenoh, no CDR library, no threads
(:mod:`drivers.ros2_sink` puts these on the wire with rosbags' CDR).

The facts, with their sources, are in ``docs/ros2.md`` (from rmw_zenoh's design doc and its
released sources for Jazzy 0.2.10, Kilted 0.6.7, Lyrical 0.10.5, Rolling 0.12.0):

- data key: ``<domain>/<fq topic without the leading />/<pkg>::msg::dds_::<Name>_/RIHS01_<hex>``;
- liveliness tokens: ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP>/<enclave>/
  <namespace>/<node>[/<topic>/<type>/<hash>/<qos>]``, every ``/`` inside a part as ``%``;
- attachment: int64 LE sequence number (from 1), int64 LE publication time (ns since the
  Unix epoch), the byte 16, the 16-byte publisher GID.
"""

from __future__ import annotations

import hashlib
import math
import re
import struct
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from tracker.transforms import quat_xyzw

#: The three message types the sink publishes, and what carries the transforms.
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_WITH_COVARIANCE_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
MESSAGE_TYPES = (POSE_STAMPED, POSE_WITH_COVARIANCE_STAMPED, TF_MESSAGE)

ADMIN_SPACE = "@ros2_lv"
#: The attachment's length: 8 (sequence number) + 8 (time) + 1 (GID length) + 16 (GID).
ATTACHMENT_BYTES = 33
GID_BYTES = 16
_ATTACHMENT = struct.Struct("<qqB")

#: rmw_zenoh releases this sink speaks to (the 33-byte attachment, type hashes in keys).
SUPPORTED_DISTROS = ("jazzy", "kilted", "lyrical", "rolling")

_RIHS01 = re.compile(r"RIHS01_[0-9a-f]{64}")
_MSGTYPE = re.compile(r"([A-Za-z][A-Za-z0-9_]*)/msg/([A-Z][A-Za-z0-9]*)")
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def distro_problem(distro: str) -> str | None:
    """Why this sink cannot talk to rmw_zenoh of ``distro``, or None."""
    if distro == "humble":
        return (
            "rmw_zenoh on Humble puts TypeHashNotSupported in its keys, so its nodes never "
            f"see this sink's topics: use {', '.join(SUPPORTED_DISTROS)} (Jazzy from 0.2.5)"
        )
    if distro not in SUPPORTED_DISTROS:
        return f"one of {', '.join(SUPPORTED_DISTROS)}, got {distro!r}"
    return None


# ---------------------------------------------------------------------------- names


def name_problem(name: str, what: str = "name") -> str | None:
    """Why ``name`` is not a ROS 2 topic or namespace (absolute or relative: tokens of
    letters, digits and ``_`` not starting with a digit, joined by single ``/``), or None.
    ``"/"`` is the root namespace."""
    if name == "/":
        return None
    body = name[1:] if name.startswith("/") else name
    if not body or not all(_TOKEN.fullmatch(t) for t in body.split("/")):
        return (
            f"{what} {name!r}: ROS names are letters, digits and _ (not first a digit) "
            "between single /"
        )
    return None


def node_name_problem(name: str) -> str | None:
    """Why ``name`` is not a ROS 2 node name (one token), or None."""
    return None if _TOKEN.fullmatch(name) else f"node name {name!r}: letters, digits and _ only"


def frame_id_problem(frame: str) -> str | None:
    """Why ``frame`` is not a tf2 frame id (no spaces, no leading ``/``: tf2 refuses it)."""
    if not frame or frame.startswith("/") or any(c.isspace() for c in frame):
        return f"frame id {frame!r}: non-empty, no spaces, no leading /"
    return None


def fully_qualified(namespace: str, topic: str) -> str:
    """The absolute topic name: ``topic`` if it starts with ``/``, else under
    ``namespace`` (ROS name resolution without ``~`` and remapping)."""
    if topic.startswith("/"):
        return topic
    return f"{namespace.rstrip('/')}/{topic}"


def dds_type_name(msgtype: str) -> str:
    """``geometry_msgs/msg/PoseStamped`` → ``geometry_msgs::msg::dds_::PoseStamped_``
    (rmw_zenoh's ``_create_type_name``)."""
    m = _MSGTYPE.fullmatch(msgtype)
    if m is None:
        raise ValueError(f"not a ROS message type: {msgtype!r}")
    return f"{m[1]}::msg::dds_::{m[2]}_"


def topic_key(domain_id: int, fq_topic: str, msgtype: str, type_hash: str) -> str:
    """The Zenoh key of a topic's samples: one leading and one trailing ``/`` of the
    topic stripped, inner ``/`` kept."""
    if not _RIHS01.fullmatch(type_hash):
        raise ValueError(f"not a RIHS01 type hash: {type_hash!r}")
    return f"{int(domain_id)}/{fq_topic.strip('/')}/{dds_type_name(msgtype)}/{type_hash}"


def mangle(name: str) -> str:
    """A name as one chunk of a liveliness token: every ``/`` as ``%``."""
    return name.replace("/", "%")


# ---------------------------------------------------------------------------- QoS


class Reliability(IntEnum):
    """rmw's ``rmw_qos_reliability_policy_e``."""

    RELIABLE = 1
    BEST_EFFORT = 2


class Durability(IntEnum):
    """rmw's ``rmw_qos_durability_policy_e``."""

    TRANSIENT_LOCAL = 1
    VOLATILE = 2


KEEP_LAST = 1  # rmw's RMW_QOS_POLICY_HISTORY_KEEP_LAST


@dataclass(frozen=True)
class Qos:
    """A publisher's QoS as the liveliness token states it (history KEEP_LAST of
    ``depth``; deadline, lifespan and liveliness left at ROS's defaults)."""

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    depth: int = 10

    def keyexpr(self) -> str:
        """``rel:dur:hist,depth:dl_s,dl_ns:ls_s,ls_ns:liv,lease_s,lease_ns``. The first
        four are written as numbers, never left empty: an empty field means
        rmw_zenoh's default, and the durability default changed in Jazzy 0.2.3."""
        return (
            f"{int(self.reliability)}:{int(self.durability)}:{KEEP_LAST},{int(self.depth)}:,:,:,,"
        )


#: What a ROS tf2 broadcaster uses (tf2_ros: depth 100; the static one transient-local 1).
TF_QOS = Qos(Reliability.RELIABLE, Durability.VOLATILE, 100)
TF_STATIC_QOS = Qos(Reliability.RELIABLE, Durability.TRANSIENT_LOCAL, 1)


@dataclass(frozen=True)
class Ros2Settings:
    """What the ROS 2 sink publishes, names resolved (``[ros2]`` of the config).

    ``distro``: the ROS side's; ``namespace``: the node's (``/``: none); ``pose_topic``:
    relative to it or absolute; ``pose_type``: :data:`POSE_WITH_COVARIANCE_STAMPED` or
    :data:`POSE_STAMPED`; ``pose_qos``: its reliability and depth (volatile). Frames:
    ``base_frame`` (the robot base), ``camera_frame`` (the camera's optical frame: x right,
    y down, z forward), ``tool_frame`` (the mark's tool frame). ``tf``, ``tf_static``:
    publish those."""

    distro: str = "jazzy"
    domain_id: int = 0
    namespace: str = "/"
    node_name: str = "tracker"
    pose_topic: str = "tracker/pose"
    pose_type: str = POSE_WITH_COVARIANCE_STAMPED
    pose_qos: Qos = Qos()
    base_frame: str = "base"
    camera_frame: str = "camera_optical_frame"
    tool_frame: str = "tracker_tool"
    tf: bool = True
    tf_static: bool = True


# ---------------------------------------------------------------------------- tokens


@dataclass(frozen=True)
class Node:
    """Who publishes: ``zid`` the Zenoh session id (32 hex digits), ``node_id`` a counter
    of this session's nodes, ``namespace`` and ``name`` the ROS node's, ``enclave`` the
    security enclave (``/``: none)."""

    domain_id: int
    zid: str
    node_id: int
    namespace: str
    name: str
    enclave: str = "/"

    def _head(self, entity_id: int, kind: str) -> str:
        parts = (ADMIN_SPACE, str(int(self.domain_id)), self.zid, str(self.node_id),
                 str(entity_id), kind, mangle(self.enclave), mangle(self.namespace),
                 mangle(self.name))  # fmt: skip
        return "/".join(parts)

    def token(self) -> str:
        """The node's token (``NN``; its entity id is its node id)."""
        return self._head(self.node_id, "NN")

    def publisher_token(
        self, entity_id: int, fq_topic: str, msgtype: str, type_hash: str, qos: Qos
    ) -> str:
        """A publisher's token (``MP``)."""
        tail = (mangle(fq_topic), dds_type_name(msgtype), type_hash, qos.keyexpr())
        return "/".join((self._head(entity_id, "MP"), *tail))


#: What rmw_zenoh on Humble puts where the type hash goes.
HUMBLE_HASH = "TypeHashNotSupported"


@dataclass(frozen=True)
class EndpointToken:
    """The parts of another node's endpoint token this sink looks at: ``kind`` (``MP``,
    ``MS``, ``SS``, ``SC``), ``topic`` (absolute, ``%`` back to ``/``), ``type_name``
    (rmw_zenoh's ``pkg::msg::dds_::Name_``) and ``type_hash``."""

    kind: str
    topic: str
    type_name: str
    type_hash: str


def parse_endpoint_token(token: str) -> EndpointToken | None:
    """An endpoint token's parts, or None for a node token or anything malformed (13
    chunks or more: Lyrical and Rolling may append ``backends:``)."""
    parts = token.split("/")
    if len(parts) < 13 or parts[0] != ADMIN_SPACE or parts[5] not in ("MP", "MS", "SS", "SC"):
        return None
    return EndpointToken(parts[5], parts[9].replace("%", "/"), parts[10], parts[11])


def entity_gid(token: str) -> bytes:
    """A publisher's 16-byte GID, from its token. rmw_zenoh takes XXH3-128 of the token;
    this is BLAKE2b-128 of it (no xxhash here): as unique, and a subscriber accepts any
    16 bytes (it only tells publishers apart by them)."""
    return hashlib.blake2b(token.encode(), digest_size=GID_BYTES).digest()


# ---------------------------------------------------------------------------- attachment


def attachment(seq: int, t_unix_ns: int, gid: bytes) -> bytes:
    """The 33 bytes every sample carries: ``seq`` (from 1, per publisher), ``t_unix_ns``
    the publication's wall-clock time (ns since 1970), the byte 16, the GID. Equal to
    zenoh-ext's ``z_serialize((Int64(seq), Int64(t), gid))``."""
    if len(gid) != GID_BYTES:
        raise ValueError(f"a GID is {GID_BYTES} bytes, got {len(gid)}")
    return _ATTACHMENT.pack(int(seq), int(t_unix_ns), GID_BYTES) + bytes(gid)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """``(seq, t_unix_ns, gid)`` of an attachment; ValueError unless it is exactly the
    33-byte layout (what rmw_zenoh's deserializer would throw on)."""
    if len(data) != ATTACHMENT_BYTES:
        raise ValueError(f"an attachment is {ATTACHMENT_BYTES} bytes, got {len(data)}")
    seq, t_ns, n = _ATTACHMENT.unpack_from(data)
    if n != GID_BYTES:
        raise ValueError(f"GID length byte {n}, not {GID_BYTES}")
    return seq, t_ns, bytes(data[_ATTACHMENT.size :])


# ---------------------------------------------------------------------------- stamps


def unix_ns(t_mono_ns: int, mono_now_ns: int, unix_now_ns: int) -> int:
    """A ``time.monotonic_ns()`` time (the tracker's capture clock) on the wall clock ROS
    stamps use: shifted by the wall clock's offset read now (``unix_now − mono_now``), so
    a stamp is as right as this host's clock sync."""
    return int(t_mono_ns) + (int(unix_now_ns) - int(mono_now_ns))


def ros_time(t_unix_ns: int) -> tuple[int, int]:
    """``builtin_interfaces/Time`` (``sec`` int32, ``nanosec`` uint32) of a Unix time in ns."""
    sec, nanosec = divmod(int(t_unix_ns), 1_000_000_000)
    if not -(2**31) <= sec < 2**31:
        raise ValueError(f"{t_unix_ns} ns is beyond a ROS time")
    return sec, nanosec


# ---------------------------------------------------------------------------- content


@dataclass(frozen=True)
class PoseFields:
    """What one ``tracker.pose/1`` message puts on ROS: the tool's pose in
    ``frame`` (``"base"`` or ``"camera"``): ``position`` (3,) m, ``quaternion_xyzw`` (4,),
    ``covariance`` (36,) in ROS PoseWithCovariance order (m², rad²) or None, and
    ``t_capture_ns`` on the tracker's monotonic clock."""

    frame: str
    position: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    covariance: tuple[float, ...] | None
    t_capture_ns: int


def pose_fields(message: dict) -> PoseFields | None:
    """The pose of a ``tracker.pose/1`` message (the daemon's own: already valid), or None
    when it has none (``lost``, ``ambiguous``: ROS's pose messages cannot say so)."""
    if message.get("position") is None or message.get("frame") is None:
        return None
    cov = message.get("covariance")
    return PoseFields(
        frame=message["frame"],
        position=tuple(float(x) for x in message["position"]),
        quaternion_xyzw=tuple(float(x) for x in message["quaternion_xyzw"]),
        covariance=None if cov is None else tuple(float(x) for x in cov),
        t_capture_ns=int(message["t_capture_ns"]),
    )


def transform_parts(T_a_b: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(translation (3,) m, quaternion_xyzw (4,))`` of a 4×4 rigid ``T_a_b``: a tf2
    transform with ``frame_id`` a and ``child_frame_id`` b (it maps b's points into a)."""
    T = np.asarray(T_a_b, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError("expected a finite 4×4 transform")
    q = quat_xyzw(T[:3, :3])
    n = math.sqrt(sum(x * x for x in q))
    return tuple(float(x) for x in T[:3, 3]), tuple(float(x) / n for x in q)
