"""Config: the contract keys decode, errors name the key path, check-config exits 0/2."""

import subprocess
import sys
import tomllib

import pytest

from rspu import config
from rspu.cli import run

pytestmark = pytest.mark.unit

CONTRACT = """
[site]
id = "univ-iowa"          # used in topic names
latitude = 33.97562
longitude = -117.32797
altitude_m = 300.0
[camera]
model = "fisheye"
width = 960
height = 960
K = [[310.0, 0.0, 479.5], [0.0, 310.0, 479.5], [0.0, 0.0, 1.0]]
D = [0.0, 0.0, 0.0, 0.0]
rvec = [3.14159265, 0.0, 0.0]
tvec = [0.0, 0.0, 9.5]
[source]
url = "rtsp://user:pass@camera.example/stream1"
realtime = true
loop = false
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:7447"]
connect = []
config_file = ""
[metrics]
listen = "127.0.0.1:9108"
"""


def test_contract_keys_decode(tmp_path):
    p = tmp_path / "site.toml"
    p.write_text(CONTRACT)
    cfg = config.load(p)
    assert cfg.site.id == "univ-iowa" and cfg.camera.tvec == [0.0, 0.0, 9.5]
    assert cfg.zenoh.listen == ["tcp/127.0.0.1:7447"] and cfg.metrics.listen == "127.0.0.1:9108"
    assert run(["check-config", str(p)]) == 0


@pytest.mark.parametrize("patch,path", [
    ({"site": {"latitude": 91.0}}, "site.latitude"),
    ({"site": {"colour": "red"}}, "site.colour"),
    ({"background": {"cascade": {"lr": 1.5}}}, "background.cascade.lr"),
    ({"camera": {"K": [[0.0, 0, 1], [0, 1.0, 1], [0, 0, 1.0]]}}, "camera.K"),
    ({"camera": {"D": [0.0, 0.0]}}, "camera.D"),
    ({"zenoh": {"mode": "router"}}, "zenoh.mode"),
    ({"zenoh": {"listen": [7447]}}, "zenoh.listen[0]"),
    ({"metrics": {"listen": "nonsense"}}, "metrics.listen"),
    ({"nosuchsection": {}}, "nosuchsection"),
])
def test_errors_name_the_key(tmp_path, patch, path, capsys):
    with pytest.raises(config.ConfigError) as ei:
        config.from_dict(patch)
    assert ei.value.path == path
    p = tmp_path / "bad.toml"
    p.write_text(config.dumps_toml(patch) if patch.get("nosuchsection") is None else "[nosuchsection]\n")
    assert run(["check-config", str(p)]) == 2
    assert path in capsys.readouterr().err


def test_missing_and_malformed_files(tmp_path, capsys):
    assert run(["check-config", str(tmp_path / "nope.toml")]) == 2
    p = tmp_path / "broken.toml"
    p.write_text("[site\nid=")
    assert run(["check-config", str(p)]) == 2
    assert "invalid TOML" in capsys.readouterr().err


def test_toml_writer_round_trips():
    cfg = config.from_dict(tomllib.loads(CONTRACT))
    assert config.from_dict(tomllib.loads(config.to_toml(cfg))) == cfg


def test_every_key_has_a_description_and_explain_shows_it(capsys):
    assert config.undocumented() == []
    assert run(["check-config", "--explain"]) == 0
    out = capsys.readouterr().out
    assert "[tracking.gates]" in out and "gate_m = 4.0  # " in out
    assert config.from_dict(tomllib.loads(out)) == config.Config()  # the listing is valid TOML


@pytest.mark.parametrize("old,new", [
    ({"fps": 12.0}, "source.fps"),
    ({"tracking": {"gate_m": 5.0}}, "tracking.gates.gate_m"),
    ({"background": {"shadow_ratio_min": 0.3}}, "background.shadow.ratio_min"),
    ({"background": {"hold_after_m": 3.0}}, "background.hold.after_m"),
])
def test_moved_key_names_its_new_place(tmp_path, capsys, old, new):
    with pytest.raises(config.ConfigError) as ei:
        config.from_dict(old)
    assert ei.value.reason == f"moved to {new}"
    p = tmp_path / "old.toml"
    p.write_text(config.dumps_toml(old))
    assert run(["check-config", str(p)]) == 2
    assert f"moved to {new}" in capsys.readouterr().err
    assert config.from_dict(config.migrate(old)) != config.Config()


def test_flat_detection_keys_are_read_from_their_old_place_with_a_warning(tmp_path, caplog):
    """The flat [detection] keys of earlier versions: read, moved to [detection.contour] /
    [detection.learned], one warning naming every old key and its new place; given at both
    places it is an error (which one is meant cannot be known)."""
    old = {"detection": {"method": "learned", "model": "/m/x.onnx", "score_threshold": 0.4,
                         "keep_threshold": 0.2, "morph_close_px": 9, "split_merged": False,
                         "max_length_m": 14.0}}
    with caplog.at_level("WARNING", logger="rspu.config"):
        cfg = config.from_dict(old, "old.toml")
    d = cfg.detection
    assert (d.method, d.max_length_m) == ("learned", 14.0)  # these stay in [detection]
    assert (d.learned.model, d.learned.score_threshold, d.learned.keep_threshold) == \
        ("/m/x.onnx", 0.4, 0.2)
    assert (d.contour.morph_close_px, d.contour.split_merged) == (9, False)
    msg = " ".join(r.getMessage() for r in caplog.records)
    assert "old.toml" in msg and "update the file" in msg
    for k, sub in (("model", "learned"), ("score_threshold", "learned"),
                   ("keep_threshold", "learned"), ("morph_close_px", "contour"),
                   ("split_merged", "contour")):
        assert f"detection.{k} -> detection.{sub}.{k}" in msg
    assert len(caplog.records) == 1
    new = {"detection": {"method": "learned", "learned": {"model": "/m/x.onnx",
                                                          "score_threshold": 0.4,
                                                          "keep_threshold": 0.2},
                         "contour": {"morph_close_px": 9, "split_merged": False},
                         "max_length_m": 14.0}}
    assert config.from_dict(new) == cfg and config.from_dict(config.migrate(old)) == cfg
    # the new layout and overrides in the old one (e.g. a bench variant) say nothing
    caplog.clear()
    with caplog.at_level("WARNING", logger="rspu.config"):
        assert config.from_dict(new) == cfg
    assert not caplog.records
    assert config.with_overrides(config.Config(), {"detection": {"split_merged": False}}) \
        .detection.contour.split_merged is False
    both = {"detection": {"model": "a.onnx", "learned": {"model": "b.onnx"}}}
    with pytest.raises(config.ConfigError) as ei:
        config.from_dict(both)
    assert ei.value.path == "detection.model" and "detection.learned.model" in ei.value.reason
    # check-config reads an old file, warns, and explains the new keys
    p = tmp_path / "old.toml"
    p.write_text(CONTRACT + config.dumps_toml({"detection": {"min_area_m2": 2.0}}))
    r = subprocess.run([sys.executable, "-m", "rspu", "check-config", str(p)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "detection.min_area_m2 -> detection.contour.min_area_m2" \
        in r.stderr, r.stderr
    out = config.explain()
    assert "[detection.contour]" in out and "[detection.learned]" in out
    assert "score_threshold = 0.0  # " in out and "morph_close_px = 7  # " in out


def test_cached_scene_with_an_old_site_toml_is_migrated_not_rendered_again(tmp_path):
    from rspu.sim import cache

    d = tmp_path / "scene-default-60s-seed1"
    d.mkdir()
    (d / "video.mp4").write_bytes(b"")
    (d / "gt.jsonl").write_text("")
    (d / "site.toml").write_text('fps = 12.0\n\n[site]\nid = "sim-default"\n')
    assert cache.usable(d)
    cfg = config.load(d / "site.toml", site=False)  # a generated scene, not a site config
    assert cfg.source.fps == 12.0 and cfg.site.id == "sim-default"
    (d / "site.toml").write_text("[site]\nnosuchkey = 1\n")
    assert not cache.usable(d)
