"""ROS 2 from a live ``rspu run``: two real units (sites ``north`` and ``south-2``) in the same ROS
domain, an independent plain Zenoh session on loopback subscribing to what a ROS 2 Jazzy node on
rmw_zenoh_cpp would subscribe to, the CDR decoded with rosbags and compared with the tracks
batches of the same capture time."""

from __future__ import annotations

import subprocess
import sys
import time
import uuid
from collections import defaultdict
from pathlib import Path

import pytest
import zenoh

from rspu.messages import from_msgpack
from rspu.ros2 import rmw
from tests.helpers.daemon import REPO, scrape, start_daemon, stop_daemon, write_config
from tests.helpers.net import free_port, wait_for
from tests.helpers.ros2_reference import deserialize
from tests.helpers.video import make_video
from tests.helpers.zenoh_conf import zconf

pytestmark = pytest.mark.service

HASH = "RIHS01_3559bd4e62ce8a4d96e32720c02bbe656cc090bb2b3f3f91f52a7c3ab095417a"
TYPE = "autoware_perception_msgs::msg::dds_::TrackedObjects_"
SITES = {"north": "north", "south-2": "south_2"}  # site id -> its token in ROS names


def test_two_units_publish_tracked_objects_as_rmw_zenoh_does(tmp_path: Path) -> None:
    sub_ep = f"tcp/127.0.0.1:{free_port()}"
    secs = 6.0
    video = make_video(tmp_path / "v.mp4", 320, secs)
    units = {}
    for site in SITES:
        d = tmp_path / site
        d.mkdir()
        ep, mport = f"tcp/127.0.0.1:{free_port()}", free_port()
        cfg = write_config(d, video, 320, metrics=f"127.0.0.1:{mport}", site=site,
                           zenoh_sec={"mode": "peer", "listen": [ep], "connect": [sub_ep]},
                           extra={"background": {"bootstrap_frames": 5},
                                  "ros2": {"enabled": True}})
        units[site] = {"cfg": cfg, "ep": ep, "mport": mport, "log": d / "daemon.log"}

    ros: list[tuple[str, bytes, bytes | None]] = []
    tracks: list[bytes] = []
    tokens: dict[str, bool] = {}
    procs = []
    try:
        with zenoh.open(zconf("peer", listen=[sub_ep])) as sub:
            s1 = sub.declare_subscriber("0/**", lambda s: ros.append(
                (str(s.key_expr), s.payload.to_bytes(),
                 s.attachment.to_bytes() if s.attachment is not None else None)))
            s2 = sub.declare_subscriber("rspu/*/tracks", lambda s: tracks.append(
                s.payload.to_bytes()))
            s3 = sub.liveliness().declare_subscriber(
                "@ros2_lv/0/**", lambda s: tokens.__setitem__(str(s.key_expr),
                                                             s.kind == zenoh.SampleKind.PUT),
                history=True)
            for u in units.values():
                procs.append(start_daemon(u["cfg"], u["log"]))
            assert wait_for(lambda: len(tracks) > 0 and len(ros) > 0, 40), \
                units["north"]["log"].read_text()[-3000:]
            # while they run: a ROS 2 view of the graph from the liveliness tokens
            assert wait_for(lambda: sum(tokens.values()) >= 4, 10), tokens
            live = [rmw.parse_token(k) for k, up in tokens.items() if up]
            echo = subprocess.run(
                [sys.executable, "-m", "rspu", "echo", "north", "--connect", units["north"]["ep"],
                 "--ros2", "--count", "3", "--timeout", "20"],
                capture_output=True, text=True, timeout=40, cwd=REPO)

            def accounted(port: int) -> float:
                m = scrape(port)
                return sum(m.get(f'rspu_frames_total{{outcome="{o}"}}', 0)
                           for o in ("processed", "dropped", "failed"))
            for u in units.values():
                assert wait_for(lambda: accounted(u["mport"]) >= secs * 10, secs + 40)
            time.sleep(0.5)
            metrics = {site: scrape(u["mport"]) for site, u in units.items()}
            for p in procs:
                assert stop_daemon(p) < 3.0 and p.returncode == 0
            assert wait_for(lambda: not any(tokens.values()), 3), "tokens left after shutdown"
            for s in (s1, s2):
                s.undeclare()
            s3.undeclare()
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()

    # -- the graph: per unit one node and one publisher token, parsed as the graph cache does
    nodes = {e.node_name: e for e in live if e.kind == "NN"}
    pubs = {e.node_name: e for e in live if e.kind == "MP"}
    assert set(nodes) == set(pubs) == {f"rspu_{t}" for t in SITES.values()}
    for site, tok in SITES.items():
        n, p = nodes[f"rspu_{tok}"], pubs[f"rspu_{tok}"]
        assert (n.namespace, n.enclave, p.namespace) == ("/", "/", "/")
        assert p.topic == f"/rspu/{tok}/objects" and p.ros_type == \
            "autoware_perception_msgs/msg/TrackedObjects" and p.type_hash == HASH
        assert (p.qos.reliability, p.qos.durability, p.qos.history, p.qos.depth) == (1, 2, 1, 10)
        assert n.zid == p.zid and n.node_id == p.node_id
    assert nodes["rspu_north"].zid != nodes["rspu_south_2"].zid

    # -- the samples: keys, attachments
    by_key: dict[str, list] = defaultdict(list)
    for key, payload, att in ros:
        by_key[key].append((payload, att))
    expect = {site: f"0/rspu/{tok}/objects/{TYPE}/{HASH}" for site, tok in SITES.items()}
    assert set(by_key) == set(expect.values()), set(by_key)
    batches = [from_msgpack(b) for b in tracks]
    uuids: dict[str, set[bytes]] = {}
    worst = 0.0
    n_obj = 0
    for site, key in expect.items():
        samples = by_key[key]
        atts = [rmw.parse_attachment(a) for _, a in samples]  # every sample has one
        seqs = [a[0] for a in atts]
        assert seqs == list(range(1, len(samples) + 1)), seqs[:20]  # from 1, no gap
        gids = {a[2] for a in atts}
        assert gids == {pubs[f"rspu_{SITES[site]}"].gid}  # constant, the token's GID
        assert all(abs(a[1] - time.time_ns()) < 120e9 for a in atts)
        # -- the payload: every message is the tracks batch of the same capture time
        mine = {b.capture_ns: b for b in batches if b.site == site}
        ids: dict[int, bytes] = {}
        for payload, _ in samples:
            m = deserialize(payload)
            b = mine[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec]
            assert m.header.frame_id == "map" and len(m.objects) == len(b.objects)
            for o, t in zip(m.objects, b.objects):
                pos = o.kinematics.pose_with_covariance.pose.position
                worst = max(worst, abs(pos.x - t.x_m), abs(pos.y - t.y_m))
                u = bytes(o.object_id.uuid)
                assert ids.setdefault(t.track_id, u) == u  # one track -> one UUID
                assert o.kinematics.is_stationary == t.stopped
                assert o.existence_probability == pytest_approx(t.confidence)
                assert o.kinematics.twist_with_covariance.twist.linear.x == \
                    pytest_approx(t.speed_mps)
                assert (o.shape.dimensions.x, o.shape.dimensions.y) == \
                    (pytest_approx(t.length_m), pytest_approx(t.width_m))
                n_obj += 1
        assert len(set(ids.values())) == len(ids) > 0  # ... and one UUID -> one track
        assert all(uuid.UUID(bytes=u).version == 5 for u in ids.values())
        uuids[site] = set(ids.values())
        assert metrics[site]["rspu_ros2_messages_total"] == len(samples)
        assert metrics[site]["rspu_ros2_dropped_total"] == 0
        assert len(samples) == len(mine)  # one message per tracks batch
    assert n_obj > 0 and worst <= 0.01, worst
    assert not (uuids["north"] & uuids["south-2"])  # same video, same track ids: other UUIDs

    # -- rspu echo --ros2 saw the same
    assert echo.returncode == 0, echo.stderr
    lines = [x for x in echo.stdout.splitlines() if x.startswith("ros2 seq")]
    assert len(lines) == 3, echo.stdout
    assert "ROS 2 node /rspu_north, /rspu/north/objects [autoware_perception_msgs/msg/" \
           "TrackedObjects]" in echo.stderr, echo.stderr
    print(f"\nlive ROS 2: {sum(len(v) for v in by_key.values())} messages from 2 units, {n_obj} "
          f"objects, worst position difference {100 * worst:.3f} cm")


def pytest_approx(v: float, rel: float = 1e-6):
    return pytest.approx(v, rel=rel, abs=1e-6)
