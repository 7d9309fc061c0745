"""The rmw_zenoh wire conventions without ROS: golden keys and tokens from rmw_zenoh's
design doc (docs/ros2.md), the type hashes pinned, the CDR bytes against a second encoder
written here, the attachment byte by byte, stamps and what a pose message gives."""

from __future__ import annotations

import hashlib
import json
import re
import struct

import numpy as np
import pytest
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

from drivers.ros2_sink import STORES, Ros2Codec
from tracker.pipeline import PoseResult
from tracker.ros2 import (
    ATTACHMENT_BYTES,
    MESSAGE_TYPES,
    POSE_STAMPED,
    POSE_WITH_COVARIANCE_STAMPED,
    TF_MESSAGE,
    TF_QOS,
    TF_STATIC_QOS,
    Durability,
    Node,
    Qos,
    Reliability,
    attachment,
    dds_type_name,
    distro_problem,
    entity_gid,
    fully_qualified,
    name_problem,
    parse_attachment,
    pose_fields,
    ros_time,
    topic_key,
    transform_parts,
    unix_ns,
)
from tracker.schema import Status, pose_message
from tracker.transforms import T_from_rotvec

#: RIHS01 of each type, as rmw_zenoh's design doc (std_msgs/String) and the research note
#: (docs/ros2.md, matching several independent projects) give them.
PINNED = {
    POSE_STAMPED: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    POSE_WITH_COVARIANCE_STAMPED:
        "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    TF_MESSAGE: "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}  # fmt: skip
STRING = "std_msgs/msg/String"
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


# ---------------------------------------------------------------------------- hashes, keys


@pytest.mark.parametrize("distro", sorted(STORES))
def test_the_type_hashes_computed_at_start_are_the_pinned_ones(distro):
    codec = Ros2Codec(distro)
    assert codec.hashes == PINNED
    # The same code gives the design doc's own example: the algorithm, not just our table.
    assert codec.store.hash_rihs01(STRING) == STRING_HASH


#: The definitions as ROS's .msg files give them (field name, type): written here from
#: ROS's interface docs, independent of rosbags' store.
MSGS = {
    "builtin_interfaces/msg/Time": [("sec", "int32"), ("nanosec", "uint32")],
    "std_msgs/msg/Header": [("stamp", "builtin_interfaces/msg/Time"), ("frame_id", "string")],
    "std_msgs/msg/String": [("data", "string")],
    "geometry_msgs/msg/Point": [("x", "float64"), ("y", "float64"), ("z", "float64")],
    "geometry_msgs/msg/Vector3": [("x", "float64"), ("y", "float64"), ("z", "float64")],
    "geometry_msgs/msg/Quaternion": [(c, "float64") for c in "xyzw"],
    "geometry_msgs/msg/Pose": [("position", "geometry_msgs/msg/Point"),
                               ("orientation", "geometry_msgs/msg/Quaternion")],
    "geometry_msgs/msg/PoseStamped": [("header", "std_msgs/msg/Header"),
                                      ("pose", "geometry_msgs/msg/Pose")],
    "geometry_msgs/msg/PoseWithCovariance": [("pose", "geometry_msgs/msg/Pose"),
                                             ("covariance", "float64[36]")],
    "geometry_msgs/msg/PoseWithCovarianceStamped": [
        ("header", "std_msgs/msg/Header"), ("pose", "geometry_msgs/msg/PoseWithCovariance")],
    "geometry_msgs/msg/Transform": [("translation", "geometry_msgs/msg/Vector3"),
                                    ("rotation", "geometry_msgs/msg/Quaternion")],
    "geometry_msgs/msg/TransformStamped": [
        ("header", "std_msgs/msg/Header"), ("child_frame_id", "string"),
        ("transform", "geometry_msgs/msg/Transform")],
    "tf2_msgs/msg/TFMessage": [("transforms", "geometry_msgs/msg/TransformStamped[]")],
}  # fmt: skip
#: REP-2016's FieldType ids of the primitives used; a nested type is 1; a fixed array
#: adds 48, an unbounded sequence 144.
TYPE_IDS = {"int32": 6, "uint32": 7, "float64": 11, "string": 17}


def rihs01(name: str) -> str:
    """REP-2016's type hash: the type description (fields, then every referenced type
    sorted by name) as JSON with ", " and ": ", no defaults, sha256."""
    seen: dict[str, dict] = {}

    def describe(t: str) -> dict:
        fields = []
        for fname, ftype in MSGS[t]:
            base, arr = re.fullmatch(r"([^\[]+)(\[\d*\])?", ftype).groups()
            capacity = int(arr[1:-1]) if arr and arr != "[]" else 0
            offset = 0 if arr is None else (144 if arr == "[]" else 48)
            nested = "/" in base
            if nested and base not in seen:
                seen[base] = describe(base)
            fields.append({"name": fname, "type": {
                "type_id": offset + (1 if nested else TYPE_IDS[base]), "capacity": capacity,
                "string_capacity": 0, "nested_type_name": base if nested else ""}})  # fmt: skip
        return {"type_name": t, "fields": fields}

    top = describe(name)
    doc = {"type_description": top,
           "referenced_type_descriptions": [seen[k] for k in sorted(seen)]}  # fmt: skip
    text = json.dumps(doc, indent=None, separators=(", ", ": "), ensure_ascii=True)
    return "RIHS01_" + hashlib.sha256(text.encode()).hexdigest()


def test_the_pinned_hashes_follow_from_the_definitions_by_rep_2016():
    # A second computation from the .msg definitions: the pinned table is not just what
    # rosbags says; it reproduces the design doc's String example too.
    assert rihs01(STRING) == STRING_HASH
    for t, h in PINNED.items():
        assert rihs01(t) == h, t


def test_humble_is_refused_in_one_line_and_other_names_too():
    why = distro_problem("humble")
    assert "TypeHashNotSupported" in why and "\n" not in why
    assert distro_problem("iron") is not None and distro_problem("jazzy") is None
    with pytest.raises(ValueError, match="TypeHashNotSupported"):
        Ros2Codec("humble")


def test_keys_are_the_design_docs_examples():
    assert topic_key(0, "/chatter", STRING, STRING_HASH) == (
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert topic_key(0, fully_qualified("/robot1", "chatter"), STRING, STRING_HASH) == (
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    # The research note's keys for our own topics.
    assert topic_key(0, "/tracker/cam0/pose", POSE_STAMPED, PINNED[POSE_STAMPED]) == (
        "0/tracker/cam0/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3786d7d40fd2b5436"
        "7835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    )
    assert topic_key(0, "/tf", TF_MESSAGE, PINNED[TF_MESSAGE]) == (
        "0/tf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8"
        "cbf22d5abe85d020f087"
    )
    assert topic_key(42, "/a/b/", TF_MESSAGE, PINNED[TF_MESSAGE]).startswith("42/a/b/tf2_msgs")
    with pytest.raises(ValueError):
        topic_key(0, "/tf", TF_MESSAGE, "TypeHashNotSupported")  # Humble's


def test_names():
    assert dds_type_name(POSE_WITH_COVARIANCE_STAMPED) == (
        "geometry_msgs::msg::dds_::PoseWithCovarianceStamped_"
    )
    assert fully_qualified("/", "tracker/cam0/pose") == "/tracker/cam0/pose"
    assert fully_qualified("/cell", "pose") == "/cell/pose"
    assert fully_qualified("/cell", "/abs") == "/abs"
    for good in ("/", "/a", "a/b_c", "/x1/y"):
        assert name_problem(good) is None, good
    for bad in ("", "a//b", "a/", "1a", "a-b", "a b", "/a/2"):
        assert name_problem(bad) is not None, bad


# ---------------------------------------------------------------------------- tokens


def parse_token(token: str) -> dict:
    """rmw_zenoh's ``Entity::make(keyexpr)`` checks, written again from its source: the
    admin space, 9 chunks for a node and 13 for an endpoint, none empty, a known kind, and
    a QoS chunk ``keyexpr_to_qos`` accepts (6 parts; 2, 2, 2, 3 sub-parts; numbers or
    empty for the default)."""
    parts = token.split("/")
    assert parts[0] == "@ros2_lv"
    assert all(parts), f"an empty chunk in {token}"
    kind = parts[5]
    assert kind in ("NN", "MP", "MS", "SS", "SC")
    assert len(parts) == (9 if kind == "NN" else 13)
    out = {"domain": int(parts[1]), "zid": parts[2], "nid": parts[3], "id": parts[4],
           "kind": kind, "enclave": parts[6].replace("%", "/"),
           "namespace": parts[7].replace("%", "/"), "node": parts[8]}  # fmt: skip
    if kind != "NN":
        qos = parts[12].split(":")
        assert len(qos) >= 6
        sizes = [len(q.split(",")) for q in qos[2:6]]
        assert sizes[0] >= 2 and sizes[1] >= 2 and sizes[2] >= 2 and sizes[3] >= 3
        defaults = {"rel": 1, "dur": 2, "hist": 1, "depth": 42}  # rmw_zenoh's QoS::default_qos
        hist, depth = qos[2].split(",")[:2]
        raw = {"rel": qos[0], "dur": qos[1], "hist": hist, "depth": depth}
        out["qos"] = {k: int(v) if v else defaults[k] for k, v in raw.items()}
        out |= {"topic": parts[9].replace("%", "/"), "type": parts[10], "hash": parts[11]}
    return out


ZID = "8b20917502ee955ac4476e0266340d5c"  # the design doc's example


def test_the_publisher_token_is_the_design_docs_example_up_to_its_qos():
    node = Node(0, ZID, 0, "/", "talker")
    token = node.publisher_token(10, "/chatter", STRING, STRING_HASH, Qos(depth=7))
    example = (
        f"@ros2_lv/0/{ZID}/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/"
    )
    assert token.startswith(example)
    # The example leaves defaults empty ("::,7:,:,:,,"); ours writes them out, and both
    # read back as the same profile (reliable, volatile, keep-last 7).
    ours, theirs = parse_token(token), parse_token(example + "::,7:,:,:,,")
    assert ours == theirs
    assert ours["qos"] == {"rel": 1, "dur": 2, "hist": 1, "depth": 7}
    assert token.rsplit("/", 1)[1] == "1:2:1,7:,:,:,,"


def test_node_token_and_our_publishers_tokens_parse_as_a_ros_node_would():
    node = Node(3, ZID, 0, "/cell", "tracker_cam0")
    assert node.token() == f"@ros2_lv/3/{ZID}/0/0/NN/%/%cell/tracker_cam0"
    assert parse_token(node.token())["namespace"] == "/cell"
    pose = parse_token(node.publisher_token(1, "/cell/tracker/cam0/pose", POSE_STAMPED,
                                            PINNED[POSE_STAMPED], Qos()))  # fmt: skip
    assert pose["topic"] == "/cell/tracker/cam0/pose"
    assert pose["type"] == "geometry_msgs::msg::dds_::PoseStamped_"
    assert pose["qos"] == {"rel": 1, "dur": 2, "hist": 1, "depth": 10}
    static = parse_token(node.publisher_token(3, "/tf_static", TF_MESSAGE, PINNED[TF_MESSAGE],
                                              TF_STATIC_QOS))  # fmt: skip
    assert static["qos"] == {"rel": 1, "dur": 1, "hist": 1, "depth": 1}
    assert (
        parse_token(node.publisher_token(2, "/tf", TF_MESSAGE, PINNED[TF_MESSAGE], TF_QOS))["qos"][
            "depth"
        ]
        == 100
    )
    best = Qos(Reliability.BEST_EFFORT, Durability.VOLATILE, 5).keyexpr()
    assert best == "2:2:1,5:,:,:,,"


def test_gids_are_16_bytes_and_differ_between_publishers():
    a, b = entity_gid("@ros2_lv/0/x/0/1/MP/a"), entity_gid("@ros2_lv/0/x/0/2/MP/a")
    assert len(a) == len(b) == 16 and a != b
    assert entity_gid("@ros2_lv/0/x/0/1/MP/a") == a  # the same token: the same GID


# ---------------------------------------------------------------------------- attachment


def test_the_attachment_byte_by_byte():
    gid = bytes(range(0xA0, 0xB0))
    att = attachment(1, 0x0102030405060708, gid)
    assert len(att) == ATTACHMENT_BYTES == 33
    assert att[0:8] == bytes([1, 0, 0, 0, 0, 0, 0, 0])  # int64 LE sequence number
    assert att[8:16] == bytes([8, 7, 6, 5, 4, 3, 2, 1])  # int64 LE ns since 1970
    assert att[16] == 0x10  # the GID's length, as zenoh-cpp writes a std::array
    assert att[17:] == gid
    # What rmw_zenoh's zenoh::ext::Serializer writes, and its Deserializer reads back.
    as_zenoh = zenoh.ext.z_serialize(
        (zenoh.ext.Int64(1), zenoh.ext.Int64(0x0102030405060708), gid)
    ).to_bytes()
    assert att == as_zenoh
    seq, t, g = zenoh.ext.z_deserialize(
        tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], zenoh.ZBytes(att)
    )
    assert (seq, t, g) == (1, 0x0102030405060708, gid)
    assert parse_attachment(att) == (1, 0x0102030405060708, gid)


def test_malformed_attachments_are_refused():
    att = attachment(5, 10, bytes(16))
    for bad in (att[:-1], att + b"\0", att[:16] + b"\x0f" + att[17:]):
        with pytest.raises(ValueError):
            parse_attachment(bad)
    with pytest.raises(ValueError):
        attachment(1, 1, bytes(15))


# ---------------------------------------------------------------------------- stamps


def test_a_monotonic_capture_time_becomes_a_wall_clock_stamp():
    # Captured 2 ms before "now"; the wall clock is 1.7e18 ns ahead of the monotonic one.
    mono_now, unix_now = 5_000_000_000, 1_700_000_005_000_000_000
    t = unix_ns(mono_now - 2_000_000, mono_now, unix_now)
    assert t == unix_now - 2_000_000
    assert ros_time(t) == (1_700_000_004, 998_000_000)
    assert ros_time(0) == (0, 0)
    with pytest.raises(ValueError):
        ros_time(2**31 * 10**9)  # past 2038: beyond builtin_interfaces/Time's int32


# ---------------------------------------------------------------------------- CDR


def _align(buf: bytearray, n: int) -> None:
    # XCDR1: a primitive sits at a multiple of its size, counted from after the header.
    buf.extend(b"\0" * (-(len(buf) - 4) % n))


def _u32(buf: bytearray, v: int, fmt: str = "<I") -> None:
    _align(buf, 4)
    buf.extend(struct.pack(fmt, v))


def _f64s(buf: bytearray, *vals: float) -> None:
    _align(buf, 8)
    buf.extend(struct.pack(f"<{len(vals)}d", *vals))


def _string(buf: bytearray, s: str) -> None:
    data = s.encode() + b"\0"
    _u32(buf, len(data))
    buf.extend(data)


def _header(buf: bytearray, sec: int, nanosec: int, frame_id: str) -> None:
    _u32(buf, sec, "<i")
    _u32(buf, nanosec)
    _string(buf, frame_id)


def ref_pose(t_ns: int, frame_id: str, p, q, cov=None) -> bytes:
    """PoseStamped (``cov`` None) or PoseWithCovarianceStamped, by hand."""
    buf = bytearray(b"\x00\x01\x00\x00")  # CDR little-endian, options 0
    _header(buf, *divmod(t_ns, 10**9), frame_id)
    _f64s(buf, *p, *q)
    if cov is not None:
        _f64s(buf, *cov)
    return bytes(buf)


def ref_tf(items) -> bytes:
    """TFMessage of ``(t_ns, parent, child, translation, quaternion_xyzw)``, by hand."""
    buf = bytearray(b"\x00\x01\x00\x00")
    _u32(buf, len(items))
    for t_ns, parent, child, tr, q in items:
        _header(buf, *divmod(t_ns, 10**9), parent)
        _string(buf, child)
        _f64s(buf, *tr, *q)
    return bytes(buf)


T_NS = 1_766_534_400_123_456_789
P, Q = (0.1, -0.25, 0.6), (0.0, 0.6, 0.0, 0.8)


@pytest.mark.parametrize("frame", ["base", "b", "cam0_optical_frame", "abcdefg"])
def test_pose_cdr_is_byte_equal_to_a_second_encoder_and_round_trips(frame):
    codec = Ros2Codec("jazzy")
    cov = [float(i) for i in range(36)]
    got = codec.pose(POSE_WITH_COVARIANCE_STAMPED, T_NS, frame, P, Q, cov)
    assert got[:4] == b"\x00\x01\x00\x00"
    assert got == ref_pose(T_NS, frame, P, Q, cov)
    back = codec.decode(got, POSE_WITH_COVARIANCE_STAMPED)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == divmod(T_NS, 10**9)
    assert back.header.frame_id == frame
    assert back.pose.pose.position.y == P[1] and back.pose.pose.orientation.w == Q[3]
    assert back.pose.covariance.tolist() == cov
    plain = codec.pose(POSE_STAMPED, T_NS, frame, P, Q)
    assert plain == ref_pose(T_NS, frame, P, Q)
    assert codec.decode(plain, POSE_STAMPED).pose.position.z == P[2]


def test_a_pose_with_covariance_is_never_made_without_one():
    # Zeros would read as certainty to a filter: the codec refuses rather than invent.
    codec = Ros2Codec("jazzy")
    with pytest.raises(ValueError, match="needs a covariance"):
        codec.pose(POSE_WITH_COVARIANCE_STAMPED, T_NS, "base", P, Q, None)


def test_tf_cdr_is_byte_equal_to_a_second_encoder_and_round_trips():
    codec = Ros2Codec("kilted")
    T1 = T_from_rotvec([0.1, -0.2, 0.3], [0.4, 0.5, -0.6])
    T2 = T_from_rotvec([0.0, 0.0, 0.0], [1.0, 2.0, 3.0])
    got = codec.tf([(T_NS, "base", "tracker_tool", T1), (T_NS + 1, "base", "cam0", T2)])
    tr1, q1 = transform_parts(T1)
    tr2, q2 = transform_parts(T2)
    assert got == ref_tf([(T_NS, "base", "tracker_tool", tr1, q1),
                          (T_NS + 1, "base", "cam0", tr2, q2)])  # fmt: skip
    back = codec.decode(got, TF_MESSAGE)
    assert [t.child_frame_id for t in back.transforms] == ["tracker_tool", "cam0"]
    assert back.transforms[1].transform.translation.z == 3.0
    assert ref_tf([]) == codec.tf([])  # an empty TFMessage: the header and a zero count


def test_transform_parts_are_the_rotation_and_translation():
    T = T_from_rotvec([0.0, 0.0, np.pi / 2], [1.0, 2.0, 3.0])
    tr, q = transform_parts(T)
    assert tr == (1.0, 2.0, 3.0)
    assert np.allclose(q, [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])


def test_the_stores_agree_on_the_definitions():
    # Jazzy, Kilted, Lyrical and the newest store: the same three definitions.
    ref = get_typestore(Stores.ROS2_JAZZY)
    for store in STORES.values():
        ts = get_typestore(store)
        for t in MESSAGE_TYPES:
            assert ts.fielddefs[t] == ref.fielddefs[t], (store, t)


# ---------------------------------------------------------------------------- content


def test_pose_fields_of_a_pose_message_in_the_base_frame_and_none_without_a_pose():
    T_cam_tool = T_from_rotvec([0.1, 0.2, 0.3], [0.05, -0.02, 0.5])
    T_base_cam = T_from_rotvec([0.0, 0.0, 0.5], [0.4, 0.0, 0.6])
    T_base_tool = T_base_cam @ T_cam_tool
    cov = np.diag([1e-6, 2e-6, 3e-6, 1e-4, 2e-4, 3e-4])
    res = PoseResult(seq=3, t_capture_ns=123, status=Status.OK, T_cam_tool=T_cam_tool,
                     T_base_tool=T_base_tool, covariance=cov)  # fmt: skip
    f = pose_fields(pose_message(res, "cam0", 200))
    assert f.frame == "base" and f.t_capture_ns == 123
    assert np.allclose(f.position, T_base_tool[:3, 3])
    _, q = transform_parts(T_base_tool)
    assert np.allclose(f.quaternion_xyzw, q) or np.allclose(f.quaternion_xyzw, -np.array(q))
    assert len(f.covariance) == 36
    lost = PoseResult(seq=4, t_capture_ns=5, status=Status.LOST)
    assert pose_fields(pose_message(lost, "cam0", 6)) is None
