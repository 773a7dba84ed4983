"""ETSI CPM encoder, generation rules and segmentation (rspu.v2x)."""

from __future__ import annotations

import math
from datetime import datetime, timezone

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rspu.messages import TrackBatch, TrackObject
from rspu.v2x import cpm
from rspu.v2x.bench import random_tracks
from rspu.v2x.bench import run as bench_run
from rspu.v2x.decode import decode
from rspu.v2x.rules import CpmGenerator
from rspu.v2x.spec import spec
from rspu.v2x.stream import CpmStream

LAT, LON, ALT = 33.97562, -117.32797, 300.0
NS = 1_765_000_000_000_000_000


def track(i=1, **kw) -> TrackObject:
    d = dict(track_id=i, lat=LAT, lon=LON, x_m=12.345, y_m=-3.21, speed_mps=8.0, heading_deg=45.0,
             length_m=4.5, width_m=1.8, stopped=False, age_s=2.5, pos_sigma_m=0.4,
             bbox_px=[0, 0, 10, 10])
    d.update(kw)
    return TrackObject(**d)


@pytest.fixture(scope="module")
def enc() -> cpm.CpmEncoder:
    return cpm.CpmEncoder(station_id=4242, latitude=LAT, longitude=LON, altitude_m=ALT,
                          reference_confidence_m=0.05, max_message_bytes=1 << 20)


@pytest.fixture(scope="module")
def pyc():
    pytest.importorskip("pycrate_asn1c")
    from tests.helpers import pycrate_cpm

    return pycrate_cpm.load().CPM_PDU_Descriptions.CollectivePerceptionMessage


# ------------------------------------------------------------------ time


@pytest.mark.unit
def test_timestamp_its_counts_leap_seconds():
    def ns(*a):
        return int(datetime(*a, tzinfo=timezone.utc).timestamp()) * 1_000_000_000

    assert cpm.timestamp_its(ns(2004, 1, 1)) == 0
    assert cpm.timestamp_its(ns(2007, 1, 1)) == 94_694_401_000  # the CDD's own example
    # as of 2022-01-01 TimestampIts is 5 s ahead of UTC
    assert cpm.timestamp_its(ns(2022, 1, 1)) == (ns(2022, 1, 1) // 10**6 - 1072915200000) + 5000
    assert cpm.timestamp_its(ns(2000, 1, 1)) == 0  # before the epoch: clamped
    for t in (ns(2007, 1, 1), NS + 123_000_000):
        assert cpm.unix_ns_from_its(cpm.timestamp_its(t)) == t


# ------------------------------------------------------------------ encoder


@pytest.mark.unit
def test_message_round_trip_asn1tools(enc):
    objs = [track(1), track(70001, x_m=-40.0, y_m=55.5, speed_mps=0.0, heading_deg=270.0,
                             length_m=12.0, width_m=2.5, age_s=0.3, pos_sigma_m=0.05)]
    [m] = enc.encode(NS + 7_000_000, objs, total_objects=3)
    raw = spec().decode("CollectivePerceptionMessage", m.data)
    assert raw["header"] == {"protocolVersion": 2, "messageId": 14, "stationId": 4242}
    mc = raw["payload"]["managementContainer"]
    assert mc["referenceTime"] == cpm.timestamp_its(NS + 7_000_000)
    rp = mc["referencePosition"]
    assert (rp["latitude"], rp["longitude"]) == (339756200, -1173279700)
    assert rp["positionConfidenceEllipse"]["semiMajorConfidence"] == 5
    assert rp["altitude"]["altitudeValue"] == 30000
    ids = [c["containerId"] for c in raw["payload"]["cpmContainers"]]
    assert ids == [2, 3, 5]

    d = decode(m.data, wgs84=True)
    assert d.total_objects == 3 and [o.object_id for o in d.objects] == [1, 70001 % 65536]
    a, b = d.objects
    assert abs(a.x_m - 12.345) <= 0.005 + 1e-9 and abs(a.y_m + 3.21) <= 0.005 + 1e-9
    assert a.x_conf_m == pytest.approx(0.79)  # ceil(1.96 * 0.4 m in cm)
    assert a.speed_mps == pytest.approx(8.0, abs=0.01) and a.heading_deg == pytest.approx(45.0)
    assert (a.length_m, a.width_m, a.age_s, a.classes) == (4.5, 1.8, 2.047, [(5, 70)])
    assert b.heading_deg == pytest.approx(270.0) and b.speed_mps == 0.0
    assert b.classes == [(8, 50), (6, 50)] and b.age_s == 0.3
    assert abs(b.lat - objs[1].lat) < 1e-3  # sanity: near the site
    sic = d.sensors[0]
    assert sic["sensorType"] == cpm.MONOVIDEO and sic["perceptionRegionShape"] == (
        "circular", {"radius": 600})


@pytest.mark.unit
def test_vehicle_subclass_workaround():
    """asn1tools alone encodes vehicleSubClass in 0 bits and corrupts the message (see spec.py)."""
    s = spec()
    b = s.encode("ObjectClassWithConfidence",
                 {"objectClass": ("vehicleSubClass", 5), "confidence": 70})
    # ext 0, CHOICE index 00, value 5 in 4 bits (0..14), confidence 69 in 7 bits, padding
    assert b == int("0" "00" "0101" "1000101" "00", 2).to_bytes(2, "big")


@pytest.mark.unit
def test_pycrate_decodes_the_same_values(enc, pyc):
    objs = random_tracks(12, seed=3) + [track(99, heading_deg=float("nan"), age_s=float("nan"),
                                              length_m=30.0, pos_sigma_m=float("inf"))]
    for m in enc.encode(NS, objs):
        pyc.from_uper(m.data)
        pv = pyc.get_val()
        av = spec().decode("CollectivePerceptionMessage", m.data)
        assert pv["header"] == av["header"]
        assert pv["payload"]["managementContainer"] == av["payload"]["managementContainer"]
        names = {2: "OriginatingRsuContainer", 3: "SensorInformationContainer",
                 5: "PerceivedObjectContainer"}
        for pc, ac in zip(pv["payload"]["cpmContainers"], av["payload"]["cpmContainers"]):
            assert pc["containerId"] == ac["containerId"]
            name = names[ac["containerId"]]
            assert pc["containerData"] == (name, spec().decode(name, ac["containerData"]))
        assert pyc.to_uper() == m.data  # and pycrate's re-encoding is byte-identical


@pytest.mark.unit
def test_packer_matches_asn1tools_byte_for_byte(enc):
    fields = enc.quantise(random_tracks(50, seed=1))
    assert cpm.pack_container(fields, 50) == spec().encode(
        "PerceivedObjectContainer", cpm.container_dict(fields, 50), check_constraints=True)


finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-2e3, max_value=2e3)
wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True), finite,
                 st.sampled_from([0.0, -0.0, 1e300, -1e300, 1310.70, 1310.72, -1310.72, 40.94,
                                  163.81, 25.4, 25.45, 2.0465, 359.96]))
tracks = st.builds(
    TrackObject, track_id=st.integers(min_value=-(2**70), max_value=2**70), lat=wild, lon=wild,
    x_m=wild, y_m=wild, speed_mps=wild, heading_deg=wild, length_m=wild, width_m=wild,
    stopped=st.booleans(), age_s=wild, pos_sigma_m=wild,
    bbox_px=st.just([0, 0, 1, 1]))


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(tracks, max_size=6))
def test_strange_tracks_never_raise_and_stay_in_range(enc, objs):
    fields = enc.quantise(objs)
    assert fields == [f for o in objs if (f := cpm.quantise_checked(o, 1, enc._dx, enc._dy))]
    assert len(fields) == sum(1 for o in objs if math.isfinite(o.x_m) and math.isfinite(o.y_m))
    # asn1tools with constraint checks accepts every value, and the packer agrees bit for bit
    ref = spec().encode("PerceivedObjectContainer", cpm.container_dict(fields, len(objs)),
                        check_constraints=True)
    assert cpm.pack_container(fields, len(objs)) == ref
    for m in enc.encode(NS, objs):
        d = decode(m.data)
        assert len(d.objects) == m.objects
    for f in fields:
        assert 0 <= f.object_id <= 65535
        assert -131072 <= f.x <= 131071 and -131072 <= f.y <= 131071
        assert 1 <= f.x_conf <= 4096 and 0 <= f.angle <= 3601 and f.angle != 3600
        assert -16383 <= f.vx <= 16383 and 1 <= f.length <= 256 and 1 <= f.width <= 256


ordinary = st.builds(
    TrackObject, track_id=st.integers(min_value=0, max_value=2**31), lat=st.just(0.0),
    lon=st.just(0.0), x_m=st.floats(-1400, 1400), y_m=st.floats(-1400, 1400),
    speed_mps=st.floats(0, 200), heading_deg=st.floats(-720, 720), length_m=st.floats(0, 30),
    width_m=st.floats(0, 30), stopped=st.booleans(), age_s=st.floats(0, 100),
    pos_sigma_m=st.floats(0, 25), bbox_px=st.just([0, 0, 1, 1]))


@pytest.mark.unit
@settings(max_examples=300, deadline=None)
@given(ordinary)
def test_fast_quantiser_equals_the_checked_one(o):
    assert cpm.quantise(o, 3, 0.004, -0.002) == cpm.quantise_checked(o, 3, 0.004, -0.002)


@pytest.mark.unit
def test_out_of_range_codes():
    assert cpm.q_coordinate(2000.0) == 131071 and cpm.q_coordinate(-2000.0) == -131072
    assert cpm.q_coord_conf(float("nan")) == 4096 and cpm.q_coord_conf(100.0) == 4095
    assert cpm.q_coord_conf(0.0) == 1
    assert cpm.q_velocity(200.0) == 16382 and cpm.q_velocity(-200.0) == -16383
    assert cpm.q_velocity(None) == 16383
    assert cpm.q_dimension(30.0) == 255 and cpm.q_dimension(float("nan")) == 256
    assert cpm.q_dimension(0.01) == 1 and cpm.q_cartesian_angle(359.99) == 0
    assert cpm.q_age_ms(10.0) == 2047 and cpm.q_age_ms(-1.0) == 0 and cpm.q_age_ms(None) is None


@pytest.mark.unit
def test_reference_quantisation_is_compensated():
    """Offsets are relative to the transmitted (1e-7 degree) reference: ref + offset = truth."""
    lat, lon = 48.1234567891, 11.5678901234  # more digits than the CPM carries
    e = cpm.CpmEncoder(station_id=1, latitude=lat, longitude=lon, altitude_m=500.0)
    from rspu.geometry.geo import LocalFrame

    frame = LocalFrame(lat, lon, 500.0)
    objs = [track(1, x_m=30.0, y_m=-20.0), track(2, x_m=-5.0, y_m=44.4)]
    la, lo, _ = frame.to_wgs84([o.x_m for o in objs], [o.y_m for o in objs], [0.0, 0.0])
    d = decode(e.encode(NS, objs)[0].data, wgs84=True)
    back = LocalFrame(lat, lon, 500.0)
    for o, a, b in zip(d.objects, la, lo):
        de, dn, _ = back.to_enu(o.lat, o.lon)
        te, tn, _ = back.to_enu(a, b)
        assert math.hypot(de - te, dn - tn) < 0.0075


# ------------------------------------------------------------------ segmentation


@pytest.mark.unit
def test_segmentation_respects_the_size_limit():
    e = cpm.CpmEncoder(station_id=1, latitude=LAT, longitude=LON, max_message_bytes=300)
    objs = random_tracks(30, seed=2)
    msgs = e.encode(NS, objs)
    assert len(msgs) > 1 and all(len(m.data) <= 300 for m in msgs)
    decoded = [decode(m.data) for m in msgs]
    assert [d.segment for d in decoded] == [(i + 1, len(msgs)) for i in range(len(msgs))]
    assert sorted(o.object_id for d in decoded for o in d.objects) == [o.track_id for o in objs]
    assert [bool(d.sensors) for d in decoded] == [True] + [False] * (len(msgs) - 1)
    assert all(d.total_objects == 30 and d.reference_time == decoded[0].reference_time
               for d in decoded)
    # at most 8 segments: the rest is dropped and counted
    tiny = cpm.CpmEncoder(station_id=1, latitude=LAT, longitude=LON, max_message_bytes=60)
    assert len(tiny.encode(NS, objs)) == 8 and tiny.dropped == 30 - 8


@pytest.mark.unit
def test_sensor_information_alone():
    e = cpm.CpmEncoder(station_id=1, latitude=LAT, longitude=LON)
    [m] = e.encode(NS, [], sensor_info=True)
    d = decode(m.data)
    assert d.objects == [] and d.sensors and m.objects == 0
    assert e.encode(NS, [], sensor_info=False) == []


# ------------------------------------------------------------------ generation rules


def _run(gen, frames):
    """frames: list of (t, [objects]) -> list of (t, Selection)."""
    return [(t, s) for t, objs in frames if (s := gen.select(t, objs)) is not None]


@pytest.mark.unit
def test_stopped_vehicle_repeated_at_least_once_a_second():
    gen = CpmGenerator()
    frames = [(i * 0.1, [track(7, speed_mps=0.0, stopped=True)]) for i in range(100)]
    times = [t for t, s in _run(gen, frames) if s.objects]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert times[0] == 0.0 and max(gaps) <= 1.0 + 1e-9 and min(gaps) >= 0.9 - 1e-9
    assert 10 <= len(times) <= 12  # ~1 Hz over 10 s (every 0.9 s: 1 s would pass before the next frame)


@pytest.mark.unit
def test_stopped_vehicle_with_jittery_frames_never_waits_more_than_a_second():
    import random

    rng = random.Random(5)
    gen = CpmGenerator()
    t, times = 0.0, []
    for _ in range(300):
        t += rng.uniform(0.08, 0.12)
        s = gen.select(t, [track(7, speed_mps=0.0)])
        if s is not None and s.objects:
            times.append(t)
    assert max(b - a for a, b in zip(times, times[1:])) <= 1.0


@pytest.mark.unit
def test_moving_vehicle_included_at_its_motion():
    gen = CpmGenerator()
    # 10 m/s straight north: 1 m per frame -> included every time it has moved > 4 m (5 frames)
    frames = [(i * 0.1, [track(3, x_m=0.0, y_m=i * 1.0, speed_mps=10.0, heading_deg=0.0)])
              for i in range(50)]
    sel = _run(gen, frames)
    inc = [(round(t, 3), s.reasons[3]) for t, s in sel if s.objects]
    assert inc[0] == (0.0, "new")
    assert all(r == "distance" for _, r in inc[1:])
    assert [t for t, _ in inc[:4]] == [0.0, 0.5, 1.0, 1.5]


@pytest.mark.unit
def test_speed_and_heading_changes_trigger_inclusion():
    gen = CpmGenerator()
    assert gen.select(0.0, [track(1, speed_mps=5.0, heading_deg=10.0)]).reasons == {1: "new"}
    assert gen.select(0.1, [track(1, speed_mps=5.4, heading_deg=13.0)]) is None
    assert gen.select(0.2, [track(1, speed_mps=5.6)]).reasons == {1: "speed"}
    assert gen.select(0.3, [track(1, speed_mps=5.6, heading_deg=5.9)]).reasons == {1: "heading"}
    assert gen.select(0.4, [track(1, speed_mps=5.6, heading_deg=359.0)]).reasons == {1: "heading"}
    assert gen.select(0.5, [track(1, speed_mps=5.6, heading_deg=1.0)]) is None  # 2 deg wrapped


@pytest.mark.unit
def test_rate_limit_100_ms():
    gen = CpmGenerator()
    out = _run(gen, [(i * 0.02, [track(i + 1)]) for i in range(25)])  # a new object every 20 ms
    times = [t for t, _ in out]
    assert all(b - a >= 0.1 - 1e-3 for a, b in zip(times, times[1:]))
    assert times == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    # objects that appeared during the wait are carried by the next event (when still present)
    assert [s.objects[0].track_id for _, s in out] == [1, 6, 11, 16, 21]


@pytest.mark.unit
def test_sensor_information_at_1_hz_when_nothing_is_perceived():
    gen = CpmGenerator()
    out = _run(gen, [(i * 0.1, []) for i in range(31)])
    assert [round(t, 3) for t, _ in out] == [0.0, 1.0, 2.0, 3.0]
    assert all(s.sensor_info and not s.objects for _, s in out)


@pytest.mark.unit
def test_reappearing_track_is_new_again():
    gen = CpmGenerator()
    gen.select(0.0, [track(1)])
    gen.select(0.2, [])
    assert gen.select(0.4, [track(1)]).reasons == {1: "new"}


@pytest.mark.unit
def test_stream_feeds_batches():
    st_ = CpmStream.for_site(type("S", (), {"latitude": LAT, "longitude": LON,
                                             "altitude_m": ALT})(), station_id=9)
    n = 0
    for i in range(20):
        b = TrackBatch(site="x", seq=i, capture_ns=NS + i * 100_000_000, publish_ns=0,
                       objects=[track(1, speed_mps=0.0), track(2, y_m=i * 1.0, speed_mps=10.0)])
        for m in st_.feed(b):
            d = decode(m.data)
            assert d.capture_ns == b.capture_ns
            n += 1
    assert n == st_.stats.messages and st_.stats.objects >= 4 and st_.stats.bytes > 0


@pytest.mark.unit
def test_benchmark_runs():
    rows = bench_run(counts=(1, 50), repeat=3)
    assert [r["objects"] for r in rows[:-1]] == [1, 50]
    assert rows[1]["bytes"] > rows[0]["bytes"] and rows[1]["encode_ms"] < 50.0


# ------------------------------------------------------------------ publisher thread


@pytest.mark.unit
def test_publisher_thread_puts_cpms_on_zenoh():
    import socket
    import time

    import zenoh

    from rspu.v2x.publisher import ENCODING_NAME, CpmPublisher
    from tests.helpers.zenoh_conf import zconf

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    got, sent = [], []
    site = type("S", (), {"latitude": LAT, "longitude": LON, "altitude_m": ALT})()
    with zenoh.open(zconf("peer", listen=[ep])) as a, zenoh.open(zconf("peer", connect=[ep])) as b:
        sub = b.declare_subscriber("rspu/s1/cpm", lambda smp: got.append(
            (str(smp.encoding), smp.payload.to_bytes())))
        pub = CpmPublisher(lambda: CpmStream.for_site(site, station_id=5), "s1",
                           on_sent=lambda msgs, s: sent.extend(msgs))
        pub.start(a)
        assert pub.ready.wait(10)
        time.sleep(0.5)  # the peers' interest handshake
        t0 = time.perf_counter()
        for i in range(12):
            pub.submit(TrackBatch(site="s1", seq=i, capture_ns=NS + i * 100_000_000, publish_ns=0,
                                  objects=[track(1, speed_mps=0.0)]))
            time.sleep(0.01)
        submit_s = time.perf_counter() - t0
        deadline = time.monotonic() + 5
        while len(got) < len(sent) or not sent:
            if time.monotonic() > deadline:
                break
            time.sleep(0.05)
        pub.close()
        sub.undeclare()
    assert submit_s < 0.12 + 0.5  # submit never waits for the encoder
    assert len(sent) == 2 and [d for _, d in got] == [m.data for m in sent]  # t=0 and t=0.9 s
    assert got[0][0].startswith(ENCODING_NAME)
    assert pub.errors == 0 and decode(got[1][1]).objects[0].object_id == 1


@pytest.mark.unit
def test_v2x_config_section():
    from rspu import config

    c = config.Config()
    assert (c.v2x.cpm, c.v2x.station_id, c.v2x.max_message_bytes) == (False, 0, 1100)
    c = config.from_dict({"v2x": {"cpm": True, "station_id": 4294967295,
                                  "max_message_bytes": 300}})
    assert c.v2x.cpm and c.v2x.station_id == 2**32 - 1
    for bad in ({"station_id": -1}, {"station_id": 2**32}, {"max_message_bytes": 10},
                {"region_radius_m": 0}, {"bogus": 1}):
        with pytest.raises(config.ConfigError, match=r"^v2x\."):
            config.from_dict({"v2x": bad})


@pytest.mark.unit
def test_classification_can_be_left_out_for_stock_asn1tools():
    """Stock asn1tools (no fix_vehicle_subclass) misreads vehicleSubClass; without the
    classification it decodes our messages like every other decoder."""
    import asn1tools

    from rspu.v2x.spec import module_paths

    stock = asn1tools.compile_files([str(p) for p in module_paths()], "uper")
    e = cpm.CpmEncoder(station_id=1, latitude=LAT, longitude=LON, max_message_bytes=1 << 20)
    objs = random_tracks(10, seed=7)
    with_cls = e.encode(NS, objs)[0].data
    e.classification = False
    without = e.encode(NS, objs)[0].data
    assert len(without) < len(with_cls)

    def poc(s, data):
        m = s.decode("CollectivePerceptionMessage", data)
        return s.decode("PerceivedObjectContainer", m["payload"]["cpmContainers"][-1]["containerData"])

    ref = poc(spec(), without)
    assert poc(stock, without) == ref and all("classification" not in o
                                              for o in ref["perceivedObjects"])
    with pytest.raises(Exception):  # the asn1tools bug this works around
        assert poc(stock, with_cls) == poc(spec(), with_cls)
    fields = e.quantise(objs)
    assert cpm.pack_container(fields, 10) == spec().encode(
        "PerceivedObjectContainer", cpm.container_dict(fields, 10), check_constraints=True)


@pytest.mark.unit
def test_echo_formatting_and_json(enc):
    import json

    from rspu.v2x.decode import format_cpm, to_dict

    objs = [track(5), track(6, heading_deg=float("nan"), speed_mps=float("nan"))]
    d = decode(enc.encode(NS, objs)[0].data, wgs84=True)
    text = format_cpm(d, latency_ms=12.5)
    assert text.startswith("cpm station 4242") and "+sensor" in text and "latency" in text
    assert "id     5  lat 33.97" in text and "speed   n/a" in text and "car" in text
    j = json.loads(json.dumps(to_dict(d)))
    assert j["objects"][0]["object_id"] == 5 and abs(j["objects"][0]["lat"] - LAT) < 1e-3
