"""The geo anchor and north from road points read off a map (rspu.calib.anchor; `calibrate
anchor` and `calibrate auto --map-point`): exact recovery, noise within the predicted
uncertainty, the height check and --rescale, and each bad input refused (exit 2, named)."""

from __future__ import annotations

import argparse
import math
import tomllib

import numpy as np
import pytest

from rspu import cli, config
from rspu.calib import anchor, selfcal, synth
from rspu.calib.auto import site_toml
from rspu.calib.disc import Disc
from rspu.geometry.camera import FisheyeCamera
from rspu.geometry.geo import LocalFrame

W = H = 480
F = 150.0
HEIGHT = 9.0
BEARING = 57.0  # the truth: the local frame's north turned clockwise by this is true north
LAT0, LON0 = 42.2294, -83.7390  # the true pole foot


def _estimate(h: float = HEIGHT) -> selfcal.Estimate:
    """What calibrate auto leaves: the camera in a local frame at its pole foot."""
    K = np.array([[F, 0, W / 2 - 0.5], [0, F, H / 2 - 0.5], [0, 0, 1.0]])
    R = synth.look_down_rotation(0.0, 3.0, 60.0)
    th = math.radians(93)
    disc = Disc(K[0, 2], K[1, 2], F * th * (1 - 0.03 * th * th), 0.3, 1000, 0.0)
    return selfcal.Estimate(K, np.array([-0.03, 0, 0, 0.0]), R, h, W, H, disc, 186.0,
                            sigma={"height_m": 0.02 * h, "tilt_deg": 0.3, "k1": 0.01,
                                   "f_px": 2.0, "cx_px": 0.5, "cy_px": 0.5},
                            position_sigma={10.0: 0.2, 30.0: 0.5, 50.0: 1.0})


def _true_camera() -> FisheyeCamera:
    est = _estimate()
    return est.camera(BEARING)  # in true ENU at the pole foot


def _points(enu: list[tuple[float, float]], px_noise=0.0, map_noise=0.0, rng=None):
    """Map points of true road points (ENU m from the pole foot): pixels of the true camera."""
    t = _true_camera()
    P = np.array([[e, n, 0.0] for e, n in enu])
    uv = t.world_to_pixel(P)
    if rng is not None:
        uv = uv + rng.normal(0, px_noise, uv.shape)
        P = P + np.c_[rng.normal(0, map_noise, (len(P), 2)), np.zeros(len(P))]
    lat, lon, _ = LocalFrame(LAT0, LON0, 0.0).to_wgs84(P[:, 0], P[:, 1], np.zeros(len(P)))
    return [anchor.MapPoint(float(u), float(v), float(a), float(b))
            for (u, v), a, b in zip(uv, lat, lon)]


def _arg(p: anchor.MapPoint) -> str:
    return f"{p.u:.4f},{p.v:.4f}={p.lat:.9f},{p.lon:.9f}"


def _config(tmp_path, h: float = HEIGHT, name="site.toml"):
    """An unanchored site config as calibrate auto writes it (comments included)."""
    p = tmp_path / name
    p.write_text(site_toml(_estimate(h), "clip.mp4", "s", 10.0, None, None))
    return p


def _foot_error_m(an: anchor.Anchor) -> float:
    e, n, _ = LocalFrame(LAT0, LON0, 0.0).to_enu(an.lat, an.lon)
    return math.hypot(e, n)


TRI = [(14.0, 6.0), (-10.0, -16.0), (4.0, -22.0)]


@pytest.mark.unit
def test_recovers_a_known_bearing_and_anchor_from_exact_points():
    local = _estimate().camera(0.0)
    for pts in (_points(TRI), _points(TRI[:2])):
        an = anchor.fit_anchor(pts, local)
        assert abs((an.bearing_deg - BEARING + 180) % 360 - 180) < 1e-6
        assert _foot_error_m(an) < 1e-4
        assert abs(an.scale_points - 1) < 1e-7 and an.scale_applied == 1.0
        assert max(r.resid_m for r in an.points) < 1e-4
        # the anchored camera puts each pixel on its map point
        cam = anchor.anchored_camera(local, an)
        fr = LocalFrame(an.lat, an.lon, 0.0)
        for p in pts:
            g = cam.pixel_to_ground(np.array([[p.u, p.v]]))[0]
            e, n, _ = fr.to_enu(p.lat, p.lon)
            assert math.hypot(g[0] - e, g[1] - n) < 1e-4
    assert any("third point" in w for w in an.warnings)  # two points: said how little is checked


@pytest.mark.unit
def test_noise_stays_within_the_predicted_uncertainty():
    """2 px clicks, 0.5 m map error, 30 m apart: error / predicted sigma has an RMS near 1
    (measured 0.9-1.1 on the random sites: rspu calib-bench --mode anchor)."""
    local = _estimate().camera(0.0)
    rng = np.random.default_rng(5)
    zb, za, refused = [], [], 0
    for _ in range(60):
        a, r = rng.uniform(0, 2 * math.pi), rng.uniform(3, 15)
        mid = r * np.array([math.cos(a), math.sin(a)])
        b = rng.uniform(0, math.pi)
        dv = 15 * np.array([math.cos(b), math.sin(b)])
        pts = _points([tuple(mid + dv), tuple(mid - dv)], 2.0, 0.5, rng)
        try:
            an = anchor.fit_anchor(pts, local, sigma_px=2.0, sigma_map_m=0.5)
        except anchor.AnchorError:
            refused += 1
            continue
        zb.append(((an.bearing_deg - BEARING + 180) % 360 - 180) / an.sigma_bearing_deg)
        za.append(_foot_error_m(an) / (math.sqrt(2) * an.sigma_anchor_m))
    assert refused <= 1
    for z in (zb, za):
        rms = float(np.sqrt(np.mean(np.square(z))))
        assert 0.75 < rms < 1.3, rms


@pytest.mark.unit
def test_height_check_refuses_or_rescales_a_wrong_height(tmp_path, capsys):
    """Precise points (0.5 px, 0.1 m) say the height is 12 % off: refused by default (beyond
    its 2 %), --rescale takes the points' scale (height within 1 %, anchor within 0.05 m)."""
    local = _estimate(h=HEIGHT * 1.12).camera(0.0)
    pts = _points(TRI)
    kw = {"sigma_px": 0.5, "sigma_map_m": 0.1}
    with pytest.raises(anchor.AnchorError, match="implies a height of 9.00 m"):
        anchor.fit_anchor(pts, local, **kw)
    an = anchor.fit_anchor(pts, local, rescale=True, **kw)
    cam = anchor.anchored_camera(local, an)
    assert abs(cam.height_m - HEIGHT) / HEIGHT < 0.01
    assert _foot_error_m(an) < 0.05
    # 8 % off with a 3 % height sigma: kept, with a warning
    an = anchor.fit_anchor(pts, _estimate(h=HEIGHT * 1.08).camera(0.0), height_sigma=0.03, **kw)
    assert an.scale_applied == 1.0 and any("height may be off" in w for w in an.warnings)


@pytest.mark.unit
def test_anchor_command_writes_a_new_config_and_keeps_the_input(tmp_path, capsys):
    src = _config(tmp_path)
    before = src.read_text()
    out = tmp_path / "anchored.toml"
    pts = _points(TRI)
    args = ["calibrate", "anchor", "--config", str(src), "--out", str(out)]
    for p in pts:
        args += ["--map-point", _arg(p)]
    assert cli.run(args) == 0
    o = capsys.readouterr().out
    assert "resid_m" in o and "bearing 57.00 deg" in o
    assert src.read_text() == before
    text = out.read_text()
    assert "# anchor: geo anchor from 3 map points" in text and "geo anchor: NONE" not in text
    assert "no --pole" not in text
    cfg = config.load(out, site=False)
    assert abs(cfg.site.latitude - LAT0) < 1e-7 and abs(cfg.site.longitude - LON0) < 1e-7
    cam = FisheyeCamera.from_config(cfg.camera)
    t = _true_camera()
    assert np.allclose(cam.R, t.R, atol=1e-7) and abs(cam.height_m - HEIGHT) < 1e-6
    # an existing --out is not replaced without --force
    out.write_text("# mine\n")
    assert cli.run(args) == 2
    assert "--force" in capsys.readouterr().err and out.read_text() == "# mine\n"
    assert cli.run(args + ["--force"]) == 0
    # --write updates in place; a second anchoring replaces the first one's comments
    assert cli.run(args[:4] + ["--write"] + args[6:]) == 0
    assert cli.run(args[:4] + ["--write"] + args[6:]) == 0
    assert src.read_text().count("# anchor: north:") == 1


def _bad(tmp_path, capsys, points: list[str], extra: list[str] = ()) -> str:
    src = _config(tmp_path)
    args = ["calibrate", "anchor", "--config", str(src), "--out", str(tmp_path / "o.toml")]
    for p in points:
        args += ["--map-point", p]
    with pytest.raises(SystemExit) as e:  # argparse's own refusals exit 2 as well
        raise SystemExit(cli.run(args + list(extra)))
    assert e.value.code == 2
    assert not (tmp_path / "o.toml").exists()
    return capsys.readouterr().err


@pytest.mark.unit
def test_bad_inputs_exit_2_naming_what_is_wrong(tmp_path, capsys):
    a, b, c = (_arg(p) for p in _points(TRI))
    err = _bad(tmp_path, capsys, [a])
    assert "--map-point: need at least two points (got 1)" in err
    near = _points([(10.0, 0.0), (14.0, 3.0)])
    err = _bad(tmp_path, capsys, [_arg(p) for p in near])
    assert "--map-point: the points are at most 5.0 m apart" in err
    err = _bad(tmp_path, capsys, [a, "500,20=42.2294,-83.7390"])
    assert "--map-point #2 (500,20=42.2294,-83.7390): pixel outside the 480x480 image" in err
    err = _bad(tmp_path, capsys, [a, "5,5=42.2294,-83.7390"])
    assert "#2" in err and "outside the lens disc" in err
    # inside the disc but looking above the horizon: along the row through the centre
    cam = _estimate().camera(0.0)
    d = cam.pixel_to_world_ray(np.c_[np.arange(0, W, 1.0), np.full(W, H / 2 - 0.5)])
    disc = anchor.disc_from_comments(_config(tmp_path).read_text())
    us = [u for u in range(W) if d[u, 2] > 0.005 and abs(u - disc.cx) < disc.radius - 1]
    err = _bad(tmp_path, capsys, [a, f"{us[0]},239.5=42.2294,-83.7390"])
    assert "#2" in err and "above the horizon" in err
    err = _bad(tmp_path, capsys, [a, "240,100=nan,-83.7390"])
    assert "--map-point" in err and "finite" in err
    err = _bad(tmp_path, capsys, [a, "240,100=95.0,-83.7390"])
    assert "--map-point" in err and "latitude must be in -90..90" in err
    err = _bad(tmp_path, capsys, [a, "240,100=-83.7390,42.2294"])  # LON,LAT: far away
    assert "--map-point" in err and "kilometres apart" in err
    err = _bad(tmp_path, capsys, [a, "240,100"])
    assert "--map-point" in err and "U,V=LAT,LON" in err
    # a third point 6 m off on the map: the points disagree, the bad one is named
    moved = _points([(TRI[2][0] + 6.0, TRI[2][1])])[0]
    third = _points(TRI)[2]
    bad = anchor.MapPoint(third.u, third.v, moved.lat, moved.lon)
    err = _bad(tmp_path, capsys, [a, b, _arg(bad)])
    assert err.startswith("rspu calibrate anchor: --map-point #3") and "disagree" in err
    # two points whose spacing the height cannot explain (a wrong point, or a wrong height)
    far = _points([(TRI[1][0] * 1.5, TRI[1][1] * 1.5)])[0]
    second = _points(TRI)[1]
    err = _bad(tmp_path, capsys, [a, _arg(anchor.MapPoint(second.u, second.v, far.lat, far.lon))])
    assert "implies a height" in err and "--rescale" in err


@pytest.mark.unit
def test_anchor_refuses_a_config_with_road_geometry_of_the_old_frame(tmp_path, capsys):
    src = _config(tmp_path)
    src.write_text(src.read_text().replace(
        "[roi]\n", "[roi]\npolygons_enu = [[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]]\n"))
    config.load(src, site=False)
    args = ["calibrate", "anchor", "--config", str(src), "--out", str(tmp_path / "o.toml")]
    for p in _points(TRI):
        args += ["--map-point", _arg(p)]
    assert cli.run(args) == 2
    assert "roi.polygons_enu" in capsys.readouterr().err


@pytest.mark.unit
def test_auto_refuses_map_points_with_pole_or_bearing_and_a_single_point(tmp_path, capsys):
    a, b, _ = (_arg(p) for p in _points(TRI))
    out = tmp_path / "s.toml"
    rc = cli.run(["calibrate", "auto", "clip.mp4", "--out", str(out), "--map-point", a,
                  "--map-point", b, "--bearing", "30"])
    assert rc == 2
    assert "--map-point" in (e := capsys.readouterr().err) and "--pole/--bearing" in e
    rc = cli.run(["calibrate", "auto", "clip.mp4", "--out", str(out), "--map-point", a])
    assert rc == 2 and "need at least two points" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.unit
def test_auto_anchors_its_estimate_from_map_points(tmp_path):
    """calibrate auto --map-point: the fitted pole and bearing go into the written config as
    --pole/--bearing would, with the anchor's comments."""
    from rspu.cmd import calibrate as cmd

    est = _estimate()
    args = argparse.Namespace(map_point=_points(TRI), pixel_sigma=2.0, map_sigma=0.5,
                              altitude=0.0, rescale=False)
    est2, pole, bearing, extra, how = cmd._auto_anchor(args, est)
    text = site_toml(est2, "clip.mp4", "s", 10.0, pole, bearing, extra_comments=extra,
                     north_from=how)
    assert "# anchor: north: bearing 57.00 deg" in text and "fitted to 3 --map-point" in text
    p = tmp_path / "s.toml"
    p.write_text(text)
    cfg = config.load(p, site=False)
    cam = FisheyeCamera.from_config(cfg.camera)
    assert np.allclose(cam.R, _true_camera().R, atol=1e-7)
    assert abs(cfg.site.latitude - LAT0) < 1e-7 and abs(cfg.site.longitude - LON0) < 1e-7
    assert tomllib.loads(text)["site"]["latitude"] == cfg.site.latitude


@pytest.mark.unit
def test_points_from_a_gcp_csv_and_none_at_all(tmp_path, capsys):
    """--map-points FILE (the GCP CSV, which calibrate check --gcps draws) gives the same fit;
    with no point at all the command says so."""
    from rspu.calib.gcp import write_gcps

    src = _config(tmp_path)
    pts = _points(TRI)
    csv = tmp_path / "pts.csv"
    write_gcps(csv, ["a", "b", "c"], [(p.u, p.v) for p in pts], [p.lat for p in pts],
               [p.lon for p in pts])
    assert cli.run(["calibrate", "anchor", "--config", str(src), "--map-points", str(csv),
                    "--map-point", _arg(pts[0])]) == 0
    assert "bearing 57.00 deg" in capsys.readouterr().out
    assert cli.run(["calibrate", "anchor", "--config", str(src)]) == 2
    assert "--map-point: need at least two points (got 0)" in capsys.readouterr().err


@pytest.mark.slow
def test_auto_with_map_points_on_a_rendered_random_site(tmp_path, capsys):
    """End to end: calibrate auto --map-point on a rendered random site (seed 201, 30 s, from the
    scene cache or rendered; 300 frames): the pole foot within 1.5 m and the image axes within
    3 deg of the truth; a third point 8 m off is refused by name, and the run is kept as an
    unanchored config (exit 2)."""
    from rspu.calib.pose import yaw_deg
    from rspu.sim import cache

    d = cache.scene("random", 30.0, 201)
    truth = FisheyeCamera.from_config(config.load(d / "site.toml", site=False).camera)
    foot = truth.pole_foot
    fr = LocalFrame(LAT0, LON0, 0.0)
    P = np.array([[foot[0] + 14, foot[1] + 6, 0], [foot[0] - 10, foot[1] - 16, 0],
                  [foot[0] + 4, foot[1] - 22, 0]])
    uv = truth.world_to_pixel(P)
    lat, lon, _ = fr.to_wgs84(P[:, 0], P[:, 1], np.zeros(3))
    pts = [f"{u:.2f},{v:.2f}={a:.8f},{b:.8f}" for (u, v), a, b in zip(uv, lat, lon)]
    base = ["calibrate", "auto", str(d / "video.mp4"), "--quiet", "--max-frames", "300"]
    out = tmp_path / "site.toml"
    args = base + ["--out", str(out)] + [x for p in pts for x in ("--map-point", p)]
    assert cli.run(args) == 0
    cfg = config.load(out, site=False)
    e, n, _ = fr.to_enu(cfg.site.latitude, cfg.site.longitude)
    assert math.hypot(e - foot[0], n - foot[1]) < 1.5
    cam = FisheyeCamera.from_config(cfg.camera)
    assert abs((yaw_deg(cam) - yaw_deg(truth) + 180) % 360 - 180) < 3.0
    _, la3, lo3 = pts[2].replace("=", ",").split(",")[1:]
    bad = pts[:2] + [pts[2].split("=")[0] + f"={float(la3):.8f},{float(lo3) + 1e-4:.8f}"]
    out2 = tmp_path / "bad.toml"
    args = base + ["--out", str(out2)] + [x for p in bad for x in ("--map-point", p)]
    capsys.readouterr()
    assert cli.run(args) == 2
    err = capsys.readouterr().err
    assert "--map-point #3" in err and "WITHOUT the anchor" in err
    assert "geo anchor: NONE" in out2.read_text()
