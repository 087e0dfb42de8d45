"""messages/keys.py (rmw_zenoh key expressions), attachment.py and typestore.py.

The two RIHS01 hashes pinned below are the published ROS 2 (Jazzy) type hashes, independent
of rosbags: std_msgs/msg/String is the rmw_zenoh documentation's example key
``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c74...``.
"""

from __future__ import annotations

import dataclasses
import re
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from messages import codec
from messages.attachment import ATTACHMENT_SIZE, Attachment, decode_attachment, encode_attachment
from messages.keys import (
    ESTIMATE_QUERY,
    TOPICS,
    camera_topic,
    dds_type_name,
    estimate_query_key,
    key_for,
    liveliness_key,
    liveliness_prefix,
    sub_key_for,
    topic,
)
from messages.typestore import MSG_DIR, PROJECT_PACKAGE, project_msg_definitions, typestore
from tests.support.msg_strategies import FAST

JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
KEY_RE = re.compile(
    r"^(?P<domain>\d+)/(?P<name>[a-z0-9_/]+)/(?P<pkg>[a-z_]+)::msg::dds_::(?P<type>[A-Za-z0-9]+)_"
    r"/RIHS01_[0-9a-f]{64}$"
)


# ---------------------------------------------------------------- keys
def test_joint_states_key_is_exactly_the_rmw_zenoh_key():
    assert (
        key_for("robot/joint_states", "sensor_msgs/msg/JointState")
        == f"0/robot/joint_states/sensor_msgs::msg::dds_::JointState_/{JOINT_STATE_HASH}"
    )


def test_rmw_zenoh_documentation_example_key():
    assert (
        key_for("chatter", "std_msgs/msg/String") == f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )


def test_domain_id_prefixes_the_key():
    assert key_for("clock", "rosgraph_msgs/msg/Clock", domain=42).startswith("42/clock/")
    assert sub_key_for("robot/joint_states", domain=3) == "3/robot/joint_states/**"
    assert sub_key_for("clock") == "0/clock/**"


@pytest.mark.parametrize("t", TOPICS, ids=lambda t: t.name)
def test_every_topic_has_a_well_formed_key(t):
    name = t.name.replace("{camera}", "front")
    key = key_for(name, t.msgtype)
    mt = KEY_RE.match(key)
    assert mt, key
    pkg, _, typ = t.msgtype.split("/")
    assert (mt["domain"], mt["name"], mt["pkg"], mt["type"]) == ("0", name, pkg, typ)
    assert key.endswith("/" + typestore().hash_rihs01(t.msgtype))
    assert not name.startswith("/")
    assert not key.endswith("/")


def test_topic_table_is_consistent():
    names = [t.name for t in TOPICS]
    assert len(names) == len(set(names)), "duplicate topic names"
    for t in TOPICS:
        assert t.msgtype in typestore().types, t.msgtype
        assert t.publisher
        assert t.subscribers
        assert t.description
        assert t.rate
    # ground truth is published by the sim only and read by nobody in the loop
    truth = topic("sim/truth")
    assert truth.publisher == "sim"
    assert "estimator" not in truth.subscribers
    assert "executor" not in truth.subscribers


def test_estimate_query_key():
    assert estimate_query_key() == f"0/{ESTIMATE_QUERY}/*"
    assert estimate_query_key("box_a", domain=2) == f"2/{ESTIMATE_QUERY}/box_a"
    # the queryable does not live in the topic key space (no key_for topic can collide)
    assert ESTIMATE_QUERY not in {t.name for t in TOPICS}
    for bad in ("Box", "box/a", "", "box a", "**"):
        with pytest.raises(ValueError, match="bad object id"):
            estimate_query_key(bad)


def test_hashes_differ_between_types_and_are_stable():
    hashes = {t.msgtype: typestore().hash_rihs01(t.msgtype) for t in TOPICS}
    assert len(set(hashes.values())) == len(hashes)
    for mt, h in hashes.items():
        assert typestore().hash_rihs01(mt) == h


@pytest.mark.parametrize(
    "name",
    [
        "/robot/joint_states",
        "Robot/joint_states",
        "robot//joint_states",
        "robot/joint_states/",
        "",
        "camera/{camera}/depth",
        "robot/joint states",
        "1robot",
        "robot/joint-states",
        "robot/*",
        "robot/**",
    ],
)
def test_bad_topic_names_rejected(name):
    with pytest.raises(ValueError, match="bad topic name"):
        key_for(name, "sensor_msgs/msg/JointState")
    with pytest.raises(ValueError, match="bad topic name"):
        sub_key_for(name)


def test_names_with_trailing_newline_rejected():
    with pytest.raises(ValueError, match="bad topic name"):
        key_for("clock\n", "rosgraph_msgs/msg/Clock")
    with pytest.raises(ValueError, match="bad topic name"):
        sub_key_for("clock\n")
    with pytest.raises(ValueError, match="bad camera id"):
        camera_topic("depth", "front\n")
    with pytest.raises(ValueError, match="bad node name"):
        liveliness_key("sim\n")
    with pytest.raises(ValueError, match="bad object id"):
        estimate_query_key("box_a\n")


def test_dds_type_name():
    assert dds_type_name("sensor_msgs/msg/Image") == "sensor_msgs::msg::dds_::Image_"
    assert dds_type_name("posegrasp_msgs/msg/PoseObservation") == (
        "posegrasp_msgs::msg::dds_::PoseObservation_"
    )


@pytest.mark.parametrize(
    ("kind", "msgtype"),
    [
        ("depth", "sensor_msgs/msg/Image"),
        ("camera_info", "sensor_msgs/msg/CameraInfo"),
        ("extrinsic", "geometry_msgs/msg/PoseWithCovarianceStamped"),
    ],
)
def test_camera_topic(kind, msgtype):
    name, t = camera_topic(kind, "front")
    assert name == f"camera/front/{kind}"
    assert t.msgtype == msgtype
    assert t.name == f"camera/{{camera}}/{kind}"
    assert key_for(name, t.msgtype).startswith(f"0/camera/front/{kind}/")


@pytest.mark.parametrize("cam", ["Front", "1front", "fr-ont", "", "a/b", "front\n", "front*"])
def test_camera_topic_bad_camera_id_rejected(cam):
    with pytest.raises(ValueError, match="bad camera id"):
        camera_topic("depth", cam)


def test_camera_topic_unknown_kind_and_unknown_topic_rejected():
    with pytest.raises(ValueError, match="unknown topic 'camera/{camera}/rgb'"):
        camera_topic("rgb", "front")
    with pytest.raises(ValueError, match="unknown topic 'nope'"):
        topic("nope")


def test_liveliness_keys():
    assert liveliness_prefix() == "posegrasp/0/node"
    assert liveliness_key("backend") == "posegrasp/0/node/backend"
    assert liveliness_key("sim", domain=5) == "posegrasp/5/node/sim"
    for bad in ("Sim", "", "a/b", "sim*", "1sim"):
        with pytest.raises(ValueError, match="bad node name"):
            liveliness_key(bad)


# ---------------------------------------------------------------- typestore
def test_project_types_are_registered_with_their_msg_fields():
    defs = project_msg_definitions()
    assert set(defs) == {f"{PROJECT_PACKAGE}/msg/{p.stem}" for p in MSG_DIR.glob("*.msg")}
    assert len(defs) == 9
    for name, text in defs.items():
        fields, consts = [], {}
        for line in text.splitlines():
            line = line.split("#", 1)[0].strip()
            if "=" in line:  # constant: "uint8 NAME = value"
                lhs, value = line.split("=")
                consts[lhs.split()[1]] = int(value)
            elif line:
                fields.append(line.split()[1])
        cls = typestore().types[name]
        got = [f.name for f in dataclasses.fields(cls) if f.name != "__msgtype__"]
        assert [f for f in got if f not in consts] == fields, name
        for c, v in consts.items():
            assert getattr(cls, c) == v, (name, c)


def test_symmetry_constants_match_types():
    sym = typestore().types["posegrasp_msgs/msg/Symmetry"]
    assert (sym.NONE, sym.DISCRETE, sym.CONTINUOUS) == tuple(
        codec.m.SYMMETRY_KINDS.index(k) for k in ("none", "discrete", "continuous")
    )


def test_estimate_constants_match_types():
    est = typestore().types["posegrasp_msgs/msg/ObjectEstimate"]
    assert est.COVARIANCE_OK == codec.m.COV_OK
    assert est.COVARIANCE_UNAVAILABLE == codec.m.COV_UNAVAILABLE


def test_typestore_is_built_once():
    assert typestore() is typestore()


# ---------------------------------------------------------------- attachment
def test_attachment_layout_is_33_bytes_rmw_zenoh():
    gid = bytes(range(16))
    raw = encode_attachment(7, 1_700_000_000_123_456_789, gid)
    assert ATTACHMENT_SIZE == 33
    assert len(raw) == 33
    assert raw[0:8] == (7).to_bytes(8, "little")
    assert raw[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert raw[16] == 0x10
    assert raw[17:] == gid


@FAST
@given(st.integers(1, 2**63 - 1), st.integers(-(2**63), 2**63 - 1), st.binary(min_size=16, max_size=16))
def test_attachment_roundtrip(seq, ns, gid):
    a = decode_attachment(encode_attachment(seq, ns, gid))
    assert a == Attachment(seq=seq, stamp_ns=ns, gid=gid)


@pytest.mark.parametrize("n", [0, 15, 17, 32])
def test_attachment_bad_gid_rejected(n):
    with pytest.raises(ValueError, match=f"gid must be 16 bytes, got {n}"):
        encode_attachment(1, 0, bytes(n))


@pytest.mark.parametrize("seq", [0, -1])
def test_attachment_seq_starts_at_1(seq):
    with pytest.raises(ValueError, match=f"seq must start at 1, got {seq}"):
        encode_attachment(seq, 0, bytes(16))
    with pytest.raises(ValueError, match=f"seq must be >= 1, got {seq}"):
        decode_attachment(struct.pack("<qqB16s", seq, 0, 16, bytes(16)))


def test_attachment_missing_rejected():
    with pytest.raises(ValueError, match="sample has no attachment"):
        decode_attachment(None)


@pytest.mark.parametrize("n", [0, 1, 16, 32, 34, 64])
def test_attachment_bad_length_rejected(n):
    with pytest.raises(ValueError, match=f"attachment must be 33 bytes, got {n}"):
        decode_attachment(bytes(n))


@pytest.mark.parametrize("glen", [0, 15, 17, 255])
def test_attachment_bad_gid_length_byte_rejected(glen):
    raw = bytearray(encode_attachment(1, 0, bytes(16)))
    raw[16] = glen
    with pytest.raises(ValueError, match=f"gid length byte must be 16, got {glen}"):
        decode_attachment(bytes(raw))


@FAST
@given(st.binary(min_size=33, max_size=33))
def test_attachment_garbage_is_value_error_or_valid(raw):
    try:
        a = decode_attachment(raw)
    except ValueError:
        return
    assert a.seq >= 1
    assert len(a.gid) == 16
    assert raw[16] == 16


@pytest.mark.parametrize(
    ("seq", "ns", "match"),
    [(2**63, 0, "seq .* does not fit int64"), (1, 2**63, "stamp_ns"), (1, -(2**63) - 1, "stamp_ns")],
)
def test_attachment_out_of_range_is_value_error(seq, ns, match):
    with pytest.raises(ValueError, match=match):
        encode_attachment(seq, ns, bytes(16))


@pytest.mark.parametrize(("seq", "ns"), [(2**63 - 1, 2**63 - 1), (1, -(2**63))])
def test_attachment_int64_limits_roundtrip(seq, ns):
    a = decode_attachment(encode_attachment(seq, ns, bytes(range(16))))
    assert (a.seq, a.stamp_ns, a.gid) == (seq, ns, bytes(range(16)))
