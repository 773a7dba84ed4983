"""TrackPublisher against real Zenoh sessions on loopback (explicit endpoints, no multicast)."""

from __future__ import annotations

import json
import socket
import time

import pytest
import zenoh

from rspu.config import ZenohConfig as ZenohCfg
from rspu.messages import TrackBatch, TrackObject, from_msgpack
from rspu.service.publish import PublishError, TrackPublisher, keys, zenoh_config
from tests.helpers.net import free_port, wait_for
from tests.helpers.zenoh_conf import zconf



def batch(seq: int) -> TrackBatch:
    obj = TrackObject(track_id=7, lat=33.9756, lon=-117.328, x_m=1.5, y_m=-2.0, speed_mps=8.3,
                      heading_deg=91.0, length_m=4.5, width_m=1.8, stopped=False, age_s=1.2,
                      pos_sigma_m=0.3, bbox_px=[1, 2, 3, 4])
    return TrackBatch(site="s1", seq=seq, capture_ns=time.time_ns(), publish_ns=0, objects=[obj])


def get_one(session: zenoh.Session, key: str):
    for r in session.get(key, timeout=2.0):
        return r
    return None


@pytest.mark.unit
def test_keys() -> None:
    assert keys("abc") == {"tracks": "rspu/abc/tracks", "status": "rspu/abc/status",
                           "alive": "rspu/abc/alive"}


@pytest.mark.unit
def test_peer_publish_get_status_liveliness() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    status = {"healthy": True, "frames": {"processed": 3}}
    pub = TrackPublisher(ZenohCfg(mode="peer", listen=[ep]), "s1", lambda: status)
    pub.open()
    try:
        with zenoh.open(zconf("peer", connect=[ep])) as sub:
            got: list[bytes] = []
            alive: list[bool] = []
            encs: list[str] = []
            s1 = sub.declare_subscriber("rspu/s1/tracks", lambda s: (
                got.append(s.payload.to_bytes()), encs.append(str(s.encoding))))
            l1 = sub.liveliness().declare_subscriber(
                "rspu/s1/alive", lambda s: alive.append(s.kind == zenoh.SampleKind.PUT), history=True)
            assert wait_for(lambda: alive == [True], 5)
            # the publisher knows the subscriber (its declaration arrived): nothing put from
            # here on is filtered out at the writer
            assert wait_for(lambda: pub.links()[1], 5), "the subscriber never matched"
            r = get_one(sub, "rspu/s1/tracks")  # nothing published yet: an error reply
            assert r is not None and r.ok is None
            sent = []
            for i in range(20):  # one at a time (see test_client_mode_through_router)
                b = batch(i)
                publish_ns, enc_s, put_s = pub.publish(b)
                assert publish_ns == b.publish_ns >= b.capture_ns and enc_s >= 0 and put_s >= 0
                sent.append(b)
                assert wait_for(lambda: len(got) == i + 1, 5), (i, len(got))
            dec = [from_msgpack(x) for x in got]
            assert encs[0] == "application/msgpack;rspu.tracks/1"
            assert [d.seq for d in dec] == list(range(20))
            assert dec[5] == sent[5]
            r = get_one(sub, "rspu/s1/tracks")
            assert r is not None and r.ok is not None
            assert from_msgpack(r.ok.payload.to_bytes()).seq == 19
            r = get_one(sub, "rspu/s1/status")
            assert json.loads(r.ok.payload.to_bytes()) == status
            pub.close()
            assert wait_for(lambda: alive == [True, False], 3), alive
            s1.undeclare()
            l1.undeclare()
    finally:
        pub.close()


@pytest.mark.service  # a real Zenoh router (in this process)
def test_client_mode_through_router() -> None:
    """Publisher and subscriber as clients of a router: every batch arrives, in order.

    Two things made this flaky (6 of 10 arrived): puts before the subscriber's declaration
    reached the publisher through the router are filtered at the writer (wait for the
    publisher's matching status, not a sleep), and tracks are put with congestion control DROP
    (a real-time stream never blocks the loop): a burst faster than the transmit thread gets
    the CPU overflows its queue on a loaded machine and the excess is dropped by design. The
    daemon puts one batch per frame, so the batches go one at a time here too, each after the
    previous one arrived: an empty queue never drops."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(zconf("router", listen=[ep])):
        pub = TrackPublisher(ZenohCfg(mode="client", listen=[], connect=[ep]), "s1", dict)
        pub.open()
        try:
            with zenoh.open(zconf("client", connect=[ep])) as sub:
                got: list[bytes] = []
                alive: list[bool] = []
                sub.declare_subscriber("rspu/s1/tracks", lambda s: got.append(s.payload.to_bytes()))
                sub.liveliness().declare_subscriber(
                    "rspu/s1/alive", lambda s: alive.append(s.kind == zenoh.SampleKind.PUT),
                    history=True)
                assert wait_for(lambda: alive == [True], 5)
                assert wait_for(lambda: pub.links()[1], 5), "the subscriber never matched"
                for i in range(10):
                    pub.publish(batch(i))
                    assert wait_for(lambda: len(got) == i + 1, 5), (i, len(got))
                assert [from_msgpack(x).seq for x in got] == list(range(10))
                pub.close()
                assert wait_for(lambda: alive == [True, False], 3)
        finally:
            pub.close()


@pytest.mark.unit
def test_config_file_applied_first_then_our_keys(tmp_path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", scouting: { multicast: { enabled: true } }, '
                 'timestamping: { enabled: { router: true, peer: true, client: true } } }')
    zc = ZenohCfg(mode="peer", listen=["tcp/127.0.0.1:7999"], config_file=str(f))
    conf = zenoh_config(zc)
    assert json.loads(conf.get_json("mode")) == "peer"  # ours on top
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    assert json.loads(conf.get_json("timestamping/enabled"))["peer"] is True  # the file's key kept


@pytest.mark.unit
def test_listen_port_in_use_is_a_clear_error() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        pub = TrackPublisher(ZenohCfg(listen=[f"tcp/127.0.0.1:{port}"]), "s1", dict)
        with pytest.raises(PublishError, match="cannot open session"):
            pub.open()
        pub.close()
