"""ROS 2 parts one by one: type hashes against the official generator, CDR against rosbags, the
rmw_zenoh wire details (attachment, QoS, tokens, GID), the field mapping and the ``[ros2]``
section. The live end-to-end test is test_ros2_live.py."""

from __future__ import annotations

import math
import time
import uuid
from pathlib import Path

import pytest
import zenoh
from zenoh import ext

from rspu import config
from rspu.messages import TrackBatch, TrackObject
from rspu.ros2 import cdr, idl, rmw
from rspu.ros2.mapping import TrackedObjectsMapper, object_uuid
from rspu.ros2.publisher import Ros2Names
from tests.helpers.ros2_reference import deserialize, official_hashes, ros_share, typestore

pytestmark = pytest.mark.unit

TRACKED_OBJECTS_HASH = "RIHS01_3559bd4e62ce8a4d96e32720c02bbe656cc090bb2b3f3f91f52a7c3ab095417a"


# ---------------------------------------------------------------- type hashes
def test_every_type_hash_equals_the_official_generator(tmp_path: Path) -> None:
    official = official_hashes(tmp_path)
    ours = {t: idl.type_hash(t) for t in idl.MESSAGES}
    assert set(ours) <= set(official), set(ours) - set(official)
    assert {t: official[t] for t in ours} == ours
    assert ours[idl.TRACKED_OBJECTS] == TRACKED_OBJECTS_HASH


def test_standard_type_hashes_equal_the_shipped_jazzy_descriptions() -> None:
    """The std/geometry/uuid/builtin .json files the ros-jazzy wheels ship (rosidl's own output
    at build time) carry the same hashes."""
    import json

    n = 0
    for t in idl.MESSAGES:
        pkg, _, name = t.split("/")
        f = ros_share() / pkg / "msg" / f"{name}.json"
        if pkg == "autoware_perception_msgs":
            continue
        shipped = json.loads(f.read_text())["type_hashes"][0]
        assert shipped["type_name"] == t and shipped["hash_string"] == idl.type_hash(t), t
        n += 1
    assert n == 14


# ---------------------------------------------------------------- CDR
def _objects(n: int = 3) -> list[cdr.TrackedObjectMsg]:
    out = []
    for i in range(n):
        out.append(cdr.TrackedObjectMsg(
            object_id=uuid.uuid4().bytes, existence_probability=0.25 * (i + 1),
            classification=[(cdr.CAR, 0.7)] if i % 2 == 0 else [(cdr.TRUCK, 0.5), (cdr.BUS, 0.5)],
            position=(10.0 * i + 0.5, -3.25, 0.75), orientation=(0.0, 0.0, 0.38, 0.92),
            pose_covariance=[float(k) for k in range(36)],
            twist=(5.0 + i, 0.1, 0.0, 0.0, 0.0, 0.02), twist_covariance=[0.5] * 36,
            acceleration=(0.1, 0.2, 0.3, 0.4, 0.5, 0.6), acceleration_covariance=[0.25] * 36,
            orientation_availability=i % 3, is_stationary=i == 1, shape_type=cdr.BOUNDING_BOX,
            footprint=[(1.0, 2.0, 0.0)] * i, dimensions=(4.5, 1.8, 1.5)))
    return out


@pytest.mark.parametrize("frame_id", ["map", "", "site_north_enu"])
def test_cdr_is_what_rosbags_reads_and_writes(frame_id: str) -> None:
    msg = cdr.TrackedObjectsMsg(stamp_ns=1_797_000_000_123_456_789, frame_id=frame_id,
                                objects=_objects(4))
    data = cdr.encode(msg)
    assert data[:4] == b"\x00\x01\x00\x00"
    r = deserialize(data)
    assert (r.header.stamp.sec, r.header.stamp.nanosec) == (1_797_000_000, 123_456_789)
    assert r.header.frame_id == frame_id and len(r.objects) == 4
    for o, ro in zip(msg.objects, r.objects):
        assert bytes(ro.object_id.uuid) == o.object_id
        assert [(c.label, round(c.probability, 6)) for c in ro.classification] == \
            [(a, round(p, 6)) for a, p in o.classification]
        k = ro.kinematics
        p = k.pose_with_covariance.pose
        assert (p.position.x, p.position.y, p.position.z) == o.position
        assert list(k.pose_with_covariance.covariance) == o.pose_covariance
        assert k.twist_with_covariance.twist.angular.z == o.twist[5]
        assert k.acceleration_with_covariance.accel.angular.x == o.acceleration[3]
        assert k.orientation_availability == o.orientation_availability
        assert k.is_stationary == o.is_stationary
        assert len(ro.shape.footprint.points) == len(o.footprint)
        assert (ro.shape.dimensions.x, ro.shape.dimensions.z) == (4.5, 1.5)
    # rosbags' own serialiser writes the same bytes (alignment and padding included)
    assert typestore().serialize_cdr(r, idl.TRACKED_OBJECTS) == data
    back = cdr.decode(data)
    assert back.stamp_ns == msg.stamp_ns and back.frame_id == frame_id
    assert [o.object_id for o in back.objects] == [o.object_id for o in msg.objects]
    assert back.objects[3].pose_covariance == msg.objects[3].pose_covariance


def test_empty_message_and_truncated_bytes() -> None:
    data = cdr.encode(cdr.TrackedObjectsMsg(stamp_ns=5, frame_id="map", objects=[]))
    assert deserialize(data).objects == [] and cdr.decode(data).objects == []
    full = cdr.encode(cdr.TrackedObjectsMsg(stamp_ns=5, frame_id="map", objects=_objects(2)))
    with pytest.raises(cdr.CdrError):
        cdr.decode(full[:-9])
    with pytest.raises(cdr.CdrError):
        cdr.decode(b"\x00\x00\x00\x00" + full[4:])  # big-endian header: not what we read


def test_compact_encoder_writes_the_same_bytes_as_the_general_one() -> None:
    objs = []
    for i in range(5):
        objs.append(cdr.CompactObject(
            uuid.uuid4().bytes, 0.5, [(cdr.CAR, 0.7)] if i % 2 else [(cdr.TRUCK, 0.5), (cdr.BUS, 0.5)],
            (1.0 * i, 2.0, 0.75), (0.0, 0.0, 0.1, 0.99), (0.1, 0.2, 0.3, 0.4, 0.5, 0.6), 3.5 + i,
            (1.0, 1.1, 1.2, 1.3, 1.4, 1.5), i % 3, i == 2, cdr.BOUNDING_BOX, (4.5, 1.8, 1.5)))
    for fid in ("map", "ab", "abcdefg"):  # first object 0 or 4 mod 8
        a = cdr.encode_compact(123, fid, objs)
        assert a == cdr.encode(cdr.TrackedObjectsMsg(stamp_ns=123, frame_id=fid,
                                                     objects=[o.expand() for o in objs]))
        assert len(deserialize(a).objects) == 5


# ---------------------------------------------------------------- rmw_zenoh wire details
def test_attachment_is_zenoh_ext_serialisation_of_seq_timestamp_gid() -> None:
    gid = bytes(range(16))
    a = rmw.attachment(7, 1_700_000_000_000_000_001, gid)
    assert len(a) == 33
    # what rmw_zenoh's AttachmentData reads: int64, int64, std::array<uint8_t, 16>
    seq, ts, g = ext.z_deserialize(tuple[ext.Int64, ext.Int64, list[ext.UInt8]], zenoh.ZBytes(a))
    assert (seq, ts, bytes(g)) == (7, 1_700_000_000_000_000_001, gid)
    assert rmw.parse_attachment(a) == (7, 1_700_000_000_000_000_001, gid)


def test_qos_keyexpr_as_rmw_zenoh_writes_and_reads_it() -> None:
    q = Ros2Names.from_config(config.Ros2Config(), "north").qos
    assert rmw.qos_to_keyexpr(q) == "::,10:,:,:,,"  # design.md: a depth-10 reliable subscription
    assert rmw.keyexpr_to_qos("::,10:,:,:,,") == q
    be = Ros2Names.from_config(config.Ros2Config(reliability="best_effort", depth=1), "x").qos
    assert rmw.qos_to_keyexpr(be) == "2::,1:,:,:,,"
    assert rmw.qos_to_keyexpr(rmw.DEFAULT_QOS) == "::,:,:,:,,"
    assert rmw.keyexpr_to_qos("1:2:1,10:0,0:60,3000:1,0,0").lifespan == (60, 3000)
    for bad in ("::,10", "9::,10:,:,:,,", "::,x:,:,:,,"):
        with pytest.raises(ValueError):
            rmw.keyexpr_to_qos(bad)


def test_names_keys_and_tokens_parse_as_the_graph_cache_reads_them() -> None:
    n = Ros2Names.from_config(config.Ros2Config(), "north-2")
    assert (n.namespace, n.node, n.topic) == ("/", "rspu_north_2", "/rspu/north_2/objects")
    assert n.key == ("0/rspu/north_2/objects/autoware_perception_msgs::msg::dds_::"
                     "TrackedObjects_/" + TRACKED_OBJECTS_HASH)
    node_tok, pub_tok = n.tokens("af59595c54ccf913eb90582b87f3699f")
    assert node_tok == "@ros2_lv/0/af59595c54ccf913eb90582b87f3699f/0/0/NN/%/%/rspu_north_2"
    assert pub_tok == ("@ros2_lv/0/af59595c54ccf913eb90582b87f3699f/0/1/MP/%/%/rspu_north_2/"
                       "%rspu%north_2%objects/autoware_perception_msgs::msg::dds_::"
                       f"TrackedObjects_/{TRACKED_OBJECTS_HASH}/::,10:,:,:,,")
    e = rmw.parse_token(pub_tok)
    assert (e.kind, e.domain_id, e.namespace, e.node_name, e.topic) == \
        ("MP", 0, "/", "rspu_north_2", "/rspu/north_2/objects")
    assert e.ros_type == "autoware_perception_msgs/msg/TrackedObjects"
    assert e.type_hash == TRACKED_OBJECTS_HASH and e.qos.depth == 10
    assert rmw.parse_token(node_tok).kind == "NN"
    # the GID is XXH3-128 of the token, low then high 64 bits little endian
    import xxhash

    h = xxhash.xxh3_128(pub_tok.encode()).intdigest()
    assert rmw.gid(pub_tok) == (h & (2**64 - 1)).to_bytes(8, "little") + \
        (h >> 64).to_bytes(8, "little")
    # namespaced, relative topic, other domain
    m = Ros2Names.from_config(config.Ros2Config(namespace="/veh/v1", topic="objects",
                                                domain_id=42, node_name="unit"), "s")
    assert m.topic == "/veh/v1/objects" and m.key.startswith("42/veh/v1/objects/")
    e = rmw.parse_token(m.tokens("abc")[1])
    assert (e.namespace, e.domain_id, e.topic) == ("/veh/v1", 42, "/veh/v1/objects")
    # what the graph cache refuses
    for bad in (pub_tok.replace("/MP/", "/XX/"), pub_tok.replace("/%/%/", "//%/"),
                pub_tok.rsplit("/", 1)[0], node_tok.replace("@ros2_lv", "@ros2")):
        with pytest.raises(ValueError):
            rmw.parse_token(bad)


def test_ros_token_makes_site_ids_valid_names() -> None:
    assert rmw.ros_token("north") == "north"
    assert rmw.ros_token("7th-ave") == "_7th_ave"
    assert rmw.ros_token("a--b__c") == "a_b_c"
    for s in ("north", "7th-ave", "a--b", "X_1"):
        assert config.ros2.name_problem(f"/rspu/{rmw.ros_token(s)}/objects") is None


# ---------------------------------------------------------------- mapping
def _obj(tid: int, **kw) -> TrackObject:
    d = dict(track_id=tid, lat=33.9, lon=-117.3, x_m=12.345, y_m=-6.789, speed_mps=8.0,
             heading_deg=90.0, length_m=4.4, width_m=1.8, stopped=False, age_s=2.0,
             pos_sigma_m=0.4, bbox_px=[0, 0, 1, 1], confidence=0.91, vel_sigma_mps=0.5,
             heading_from="velocity")
    d.update(kw)
    return TrackObject(**d)


def _batch(objs, t_ns: int, site: str = "north", seq: int = 0) -> TrackBatch:
    return TrackBatch(site=site, seq=seq, capture_ns=t_ns, publish_ns=0, objects=objs)


def test_mapping_field_by_field() -> None:
    t0 = 1_797_000_000_000_000_000
    m = TrackedObjectsMapper("north", "map")
    objs = [_obj(1), _obj(2, heading_from="footprint", heading_deg=0.0, speed_mps=0.0,
                          stopped=True, length_m=6.0),
            _obj(3, heading_from="none", length_m=12.0, confidence=None, vel_sigma_mps=None),
            _obj(4, length_m=1.2)]
    r = deserialize(m.encode(_batch(objs, t0)))
    assert (r.header.stamp.sec, r.header.stamp.nanosec, r.header.frame_id) == (1_797_000_000, 0,
                                                                                "map")
    a, b, c, d = r.objects
    p = a.kinematics.pose_with_covariance
    assert (p.pose.position.x, p.pose.position.y) == (12.345, -6.789)
    assert p.pose.position.z == pytest.approx(0.75)  # box centre of a 1.5 m car
    # heading 90 (east) = yaw 0; heading 0 (north) = yaw +90 deg
    assert (p.pose.orientation.z, p.pose.orientation.w) == pytest.approx((0.0, 1.0))
    q = b.kinematics.pose_with_covariance.pose.orientation
    assert 2 * math.degrees(math.atan2(q.z, q.w)) == pytest.approx(90.0)
    assert p.covariance[0] == p.covariance[7] == pytest.approx(0.16)
    assert p.covariance[35] == pytest.approx((0.5 / 8.0) ** 2)
    assert a.kinematics.twist_with_covariance.twist.linear.x == 8.0
    assert a.kinematics.twist_with_covariance.covariance[0] == pytest.approx(0.25)
    avail = [o.kinematics.orientation_availability for o in r.objects]
    assert avail[:3] == [2, 1, 0]  # AVAILABLE, SIGN_UNKNOWN, UNAVAILABLE
    assert c.kinematics.pose_with_covariance.pose.orientation.w == 1.0
    assert [o.kinematics.is_stationary for o in r.objects] == [False, True, False, False]
    assert a.existence_probability == pytest.approx(0.91) and c.existence_probability == 0.5
    assert [(k.label, round(k.probability, 3)) for k in a.classification] == [(1, 0.7)]
    assert [(k.label, round(k.probability, 3)) for k in b.classification] == [(2, 0.6)]
    assert [k.label for k in c.classification] == [2, 3]
    assert [(k.label, k.probability) for k in d.classification] == [(0, 1.0)]
    assert a.shape.type == 0 and (a.shape.dimensions.x, a.shape.dimensions.y) == (4.4, 1.8)
    assert a.shape.dimensions.z == pytest.approx(1.5) and c.shape.dimensions.z > 3.0
    assert list(a.shape.footprint.points) == []


def test_object_ids_stable_per_track_distinct_across_sites_and_restarts() -> None:
    t0 = 1_797_000_000_000_000_000
    a, b = TrackedObjectsMapper("north"), TrackedObjectsMapper("south")
    ids_a, ids_b = [], []
    for k in range(30):  # 3 s at 10 Hz; track 7 ages with the clock, track 8 appears later
        t = t0 + k * 100_000_000
        objs = [_obj(7, age_s=round(2.0 + 0.1 * k, 2))]
        if k >= 10:
            objs.append(_obj(8, age_s=round(0.1 * (k - 10), 2)))
        ids_a.append([o.object_id for o in a.objects(_batch(objs, t))])
        ids_b.append([o.object_id for o in b.objects(_batch(objs, t, "south"))])
    assert len({x[0] for x in ids_a}) == 1 and len({x[1] for x in ids_a[10:]}) == 1
    assert ids_a[0][0] != ids_a[10][1]
    assert ids_a[0][0] == object_uuid("north", 7, round(t0 / 1e6) - 2000).bytes
    assert not ({i for x in ids_a for i in x} & {i for x in ids_b for i in x})
    # after a restart the same track id with another start time is another object
    c = TrackedObjectsMapper("north")
    later = c.objects(_batch([_obj(7, age_s=2.0)], t0 + 3600 * 10**9))
    assert later[0].object_id != ids_a[0][0]
    # a track id that comes back younger (the worker restarted, ids start again) is new
    again = a.objects(_batch([_obj(7, age_s=0.3)], t0 + 40 * 10**8))
    assert again[0].object_id not in {x[0] for x in ids_a}
    assert uuid.UUID(bytes=again[0].object_id).version == 5


# ---------------------------------------------------------------- config
def test_ros2_section_errors_name_the_key() -> None:
    for raw, key in (({"topic": "/rspu//x"}, "ros2.topic"), ({"topic": "/a/1b"}, "ros2.topic"),
                     ({"namespace": "ns/"}, "ros2.namespace"), ({"node_name": "a/b"},
                                                                "ros2.node_name"),
                     ({"domain_id": 300}, "ros2.domain_id"), ({"depth": 0}, "ros2.depth"),
                     ({"durability": "transient_local"}, "ros2.durability"),
                     ({"reliability": "fast"}, "ros2.reliability"), ({"frame_id": ""},
                                                                     "ros2.frame_id"),
                     ({"bridge": True}, "ros2.bridge")):
        with pytest.raises(config.ConfigError) as e:
            config.from_dict({"ros2": raw})
        assert e.value.path == key, (raw, e.value)
    c = config.from_dict({"ros2": {"enabled": True, "topic": "objects", "namespace": "/v"}})
    assert c.ros2.enabled and Ros2Names.from_config(c.ros2, "s").topic == "/v/objects"
    assert not [k for k in config.undocumented() if k.startswith("ros2")]


def test_publisher_thread_drops_the_oldest_when_behind_and_numbers_what_it_sends() -> None:
    from rspu.ros2.publisher import Ros2Publisher

    sent, dropped = [], []
    p = Ros2Publisher(config.Ros2Config(enabled=True), "north", backlog=2,
                      on_sent=lambda n, s: sent.append(n), on_dropped=dropped.append)
    p.start(None)
    for k in range(50):  # faster than the thread encodes: the queue keeps the newest 2
        p.submit(_batch([_obj(i) for i in range(1, 30)], 1_797_000_000_000_000_000 + k * 10**8,
                        seq=k))
    deadline = time.monotonic() + 10
    while len(sent) + p.dropped < 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    p.close()
    assert len(sent) + sum(dropped) == 50 and p.dropped == sum(dropped) > 0
    assert p.sequence_number == len(sent) and p.errors == 0


def test_what_echo_prints_of_a_received_sample() -> None:
    from rspu.ros2 import show

    t0 = 1_797_000_000_000_000_000
    m = TrackedObjectsMapper("north")
    payload = m.encode(_batch([_obj(1), _obj(2, heading_from="footprint", stopped=True)], t0))
    gid = bytes(range(16))
    r = show.decode(payload, rmw.attachment(5, t0 + 1000, gid))
    assert (r.sequence_number, r.capture_ns, r.gid) == (5, t0, gid)
    d = show.to_dict(r)
    assert d["frame_id"] == "map" and d["gid"] == gid.hex() and len(d["objects"]) == 2
    o = d["objects"][1]
    assert o["orientation_availability"] == "SIGN_UNKNOWN" and o["is_stationary"] is True
    assert o["classification"] == [{"label": "CAR", "probability": 0.7}]
    assert o["yaw_deg"] == pytest.approx(0.0) and o["position"][:2] == [12.345, -6.789]
    text = show.format_received(r, 12.5, quiet=False)
    assert text.splitlines()[0].startswith("ros2 seq      5  objects   2")
    assert "stationary" in text.splitlines()[2] and "AVAILABLE" in text.splitlines()[1]
    with pytest.raises(ValueError):
        show.decode(payload, None)  # rmw_zenoh drops a sample without attachment; so do we
