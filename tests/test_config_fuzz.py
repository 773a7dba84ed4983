"""Bad configs, generated: every one exits 2 with the key path and never a traceback.

The base is the shipped example (configs/site.example.toml, a complete site config). Hypothesis
mutates one thing at a time: a value of the wrong type, a value outside the schema's declared
bounds, NaN/inf anywhere a number is, an unknown key, a missing [site] or [camera]. The explicit
cases the issue found (NaN K, NaN/inf rvec/tvec, tvec = 0, width = "960", max_range_m = inf, a
directory / binary / unreadable / empty-named file) are listed separately, and a few run through
real ``rspu`` subprocesses (check-config, run, replay) to see the real exit code and stderr.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import msgspec.inspect as mi
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rspu import cli, config

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "configs" / "site.example.toml"
BASE = tomllib.loads(EXAMPLE.read_text())
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])


# ----------------------------------------------------------------------------- helpers
def check(raw: dict | None = None, text: str | None = None) -> tuple[int, str]:
    """``rspu check-config`` in-process on a file holding ``raw``: (exit code, stderr)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "site.toml"
        p.write_text(config.dumps_toml(raw) if text is None else text)
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = cli.run(["check-config", str(p)])  # any exception escaping = a traceback
        return rc, err.getvalue()


def leaves(d: dict, prefix: tuple = ()) -> list[tuple[tuple, object]]:
    out = []
    for k, v in d.items():
        if isinstance(v, dict):
            out += leaves(v, prefix + (k,))
        else:
            out.append((prefix + (k,), v))
    return out


def with_value(raw: dict, path: tuple, value) -> dict:
    d = copy.deepcopy(raw)
    cur = d
    for k in path[:-1]:
        cur = cur.setdefault(k, {})
    cur[path[-1]] = value
    return d


def dotted(path: tuple) -> str:
    return ".".join(path)


def _struct_of(t):
    return getattr(t, "cls", None)


def schema_leaves(cls=None, prefix: tuple = ()) -> list[tuple[tuple, object]]:
    """(path, msgspec type info) of every scalar/list key of the schema."""
    cls = cls or config.Config
    out = []
    for f in mi.type_info(cls).fields:
        t = f.type
        while isinstance(t, mi.Metadata):  # Annotated[..., doc(...)]
            t = t.type
        if isinstance(t, mi.StructType):
            out += schema_leaves(t.cls, prefix + (f.encode_name,))
        else:
            out.append((prefix + (f.encode_name,), t))
    return out


SCHEMA = schema_leaves()
NUMERIC = [(p, t) for p, t in SCHEMA if isinstance(t, (mi.IntType, mi.FloatType))]
BOUNDED = [(p, t) for p, t in NUMERIC if any(getattr(t, a) is not None for a in ("ge", "gt", "le", "lt"))]
# every number in the base, including those inside lists (K, D, rvec, tvec, ...)
NUMBER_SITES = []
for _p, _v in leaves(BASE):
    if isinstance(_v, (int, float)) and not isinstance(_v, bool):
        NUMBER_SITES.append((_p, None))
    elif isinstance(_v, list):
        for _i, _x in enumerate(_v):
            if isinstance(_x, list):
                NUMBER_SITES += [(_p, (_i, _j)) for _j, _y in enumerate(_x) if isinstance(_y, (int, float))]
            elif isinstance(_x, (int, float)) and not isinstance(_x, bool):
                NUMBER_SITES.append((_p, (_i,)))
for _p, _t in NUMERIC:  # numbers the example leaves at their default
    if _p not in {q for q, _ in NUMBER_SITES}:
        NUMBER_SITES.append((_p, None))


def assert_rejected(rc: int, err: str, *keys: str) -> None:
    assert rc == 2, f"exit {rc}, stderr: {err!r}"
    assert "Traceback" not in err, err
    assert any(k in err for k in keys), f"key path {keys} not in: {err!r}"


@pytest.mark.unit
def test_base_is_valid():
    assert check(BASE)[0] == 0


# ----------------------------------------------------------------------------- generated
def wrong_type_for(v):
    """Values whose TOML type differs from v's (numeric strings included: width = "960")."""
    texts = st.one_of(st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=8), st.sampled_from(["960", "1.5", "nan", "true", ""]))
    tables = st.just({"x": 1})
    if isinstance(v, bool):
        return st.one_of(st.integers(-3, 3), texts, st.just([True]), tables)
    if isinstance(v, int):
        return st.one_of(texts, st.booleans(), st.floats(0.1, 99.9).filter(lambda x: x != int(x)),
                         st.just([v]), tables)
    if isinstance(v, float):
        return st.one_of(texts, st.booleans(), st.just([v]), tables)
    if isinstance(v, str):
        return st.one_of(st.integers(), st.floats(allow_nan=False), st.booleans(),
                         st.just([v]) if v else st.just([1]), tables)
    if isinstance(v, list):
        bad_item = st.one_of(st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=4), st.booleans())
        return st.one_of(st.integers(), texts, st.booleans(), tables,
                         st.lists(bad_item, min_size=1, max_size=3))
    return st.just(None)


LEAVES = [(p, v) for p, v in leaves(BASE)]


@st.composite
def wrong_type_case(draw):
    path, v = draw(st.sampled_from(LEAVES))
    return path, draw(wrong_type_for(v))


@pytest.mark.unit
@SETTINGS
@given(wrong_type_case())
def test_wrong_type_exits_2_with_key_path(case):
    path, bad = case
    rc, err = check(with_value(BASE, path, bad))
    assert_rejected(rc, err, dotted(path))


def BASE_GET(path):
    cur = BASE
    for k in path:
        cur = cur[k]
    return cur


@st.composite
def out_of_bounds_case(draw):
    path, t = draw(st.sampled_from(BOUNDED))
    integer = isinstance(t, mi.IntType)
    choices = []
    if t.ge is not None:
        choices.append(t.ge - (1 if integer else draw(st.floats(1e-3, 1e6))))
    if t.gt is not None:
        choices.append(t.gt - (0 if not integer else 0) - (0 if integer else draw(st.floats(0, 1e6))))
    if t.le is not None:
        choices.append(t.le + (1 if integer else draw(st.floats(1e-3, 1e12))))
    if t.lt is not None:
        choices.append(t.lt + (0 if integer else draw(st.floats(0, 1e6))))
    choices.append(-1e300 if not integer else -(10 ** 12))
    v = draw(st.sampled_from(choices))
    if integer:
        v = int(v)
    in_bounds = ((t.ge is None or v >= t.ge) and (t.gt is None or v > t.gt)
                 and (t.le is None or v <= t.le) and (t.lt is None or v < t.lt))
    return path, v, in_bounds


@pytest.mark.unit
@SETTINGS
@given(out_of_bounds_case())
def test_out_of_bounds_exits_2_with_key_path(case):
    path, v, in_bounds = case
    if in_bounds:  # -1e300 on a field without a lower bound
        return
    rc, err = check(with_value(BASE, path, v))
    assert_rejected(rc, err, dotted(path))


@pytest.mark.unit
@SETTINGS
@given(st.sampled_from(NUMBER_SITES), st.sampled_from([math.nan, math.inf, -math.inf]))
def test_nan_inf_anywhere_exits_2_with_key_path(site, bad):
    path, idx = site
    if idx is None:
        raw = with_value(BASE, path, bad)
    else:
        lst = copy.deepcopy(BASE_GET(path))
        if len(idx) == 1:
            lst[idx[0]] = bad
        else:
            lst[idx[0]][idx[1]] = bad
        raw = with_value(BASE, path, lst)
    rc, err = check(raw)
    assert_rejected(rc, err, dotted(path))


SECTIONS = [k for k, v in BASE.items() if isinstance(v, dict)]


@pytest.mark.unit
@SETTINGS
@given(st.sampled_from(SECTIONS + [None]),
       st.from_regex(r"[a-z][a-z_]{0,12}", fullmatch=True),
       st.one_of(st.integers(), st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=5), st.booleans()))
def test_unknown_key_exits_2_with_key_path(section, key, value):
    known = set(BASE.get(section, BASE) if section else BASE) | {p[0] for p, _ in SCHEMA}
    names = {p[-1] for p, _ in SCHEMA if (p[0] == section if section else len(p) == 1)}
    if key in known or key in names or (section and key in {p[1] for p, _ in SCHEMA if p[0] == section and len(p) > 2}):
        return
    raw = copy.deepcopy(BASE)
    (raw[section] if section else raw)[key] = value
    rc, err = check(raw)
    assert_rejected(rc, err, f"{section}.{key}" if section else key)


@pytest.mark.unit
@pytest.mark.parametrize("section", ["site", "camera"])
def test_site_config_without_site_or_camera_exits_2(section):
    """A config without [camera] or [site] would silently publish positions computed with a
    built-in default camera and origin."""
    raw = copy.deepcopy(BASE)
    del raw[section]
    rc, err = check(raw)
    assert_rejected(rc, err, section)


@pytest.mark.unit
@SETTINGS
@given(st.sets(st.sampled_from(SECTIONS), min_size=1))
def test_missing_sections_only_site_and_camera_are_required(drop):
    raw = {k: v for k, v in BASE.items() if k not in drop}
    rc, err = check(raw)
    if {"site", "camera"} & drop:
        assert_rejected(rc, err, *({"site", "camera"} & drop))
    else:
        assert rc == 0, err


# ----------------------------------------------------------------------------- the issue's list
ISSUE_CASES = {
    "K fx NaN": (("camera", "K"), [[math.nan, 0.0, 479.5], [0.0, 310.0, 479.5], [0.0, 0.0, 1.0]]),
    "K cx NaN": (("camera", "K"), [[310.0, 0.0, math.nan], [0.0, 310.0, 479.5], [0.0, 0.0, 1.0]]),
    "K cy inf": (("camera", "K"), [[310.0, 0.0, 479.5], [0.0, 310.0, math.inf], [0.0, 0.0, 1.0]]),
    "rvec NaN": (("camera", "rvec"), [math.nan, 0.0, 0.0]),
    "rvec inf": (("camera", "rvec"), [3.14, math.inf, 0.0]),
    "tvec NaN": (("camera", "tvec"), [0.0, 0.0, math.nan]),
    "tvec -inf": (("camera", "tvec"), [0.0, -math.inf, 9.5]),
    "tvec zero (camera on the road)": (("camera", "tvec"), [0.0, 0.0, 0.0]),
    "width string": (("camera", "width"), "960"),
    "height float": (("camera", "height"), 960.5),
    "max_range_m inf": (("roi", "max_range_m"), math.inf),
    "fps NaN": (("fps",), math.nan),
    "D too short": (("camera", "D"), [0.0, 0.0, 0.0]),
    "latitude string": (("site", "latitude"), "33.9"),
    "realtime string": (("source", "realtime"), "true"),
}


@pytest.mark.unit
@pytest.mark.parametrize("name", list(ISSUE_CASES))
def test_issue_cases_exit_2(name):
    path, v = ISSUE_CASES[name]
    rc, err = check(with_value(BASE, path, v))
    assert_rejected(rc, err, dotted(path))


@pytest.mark.unit
def test_d_length_message_says_exactly_4():
    rc, err = check(with_value(BASE, ("camera", "D"), [0.0, 0.0, 0.0]))
    assert rc == 2 and "camera.D" in err and ">= 4" not in err and "4" in err


# ----------------------------------------------------------------------------- files, real CLI
def _rspu(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "rspu", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=ROOT)


def _bad_file(kind: str, tmp: Path) -> Path:
    p = tmp / "site.toml"
    if kind == "directory":
        p.mkdir()
    elif kind == "binary":
        p.write_bytes(bytes(range(256)) * 8)
    elif kind == "latin1":
        p.write_bytes('[site]\nid = "caf\xe9"\n'.encode("latin-1"))
    elif kind == "unreadable":
        p.write_text(EXAMPLE.read_text())
        p.chmod(0)
    elif kind == "missing":
        pass
    elif kind == "empty":
        p.write_text("")
    elif kind == "invalid toml":
        p.write_text("[site\nid = 1\n")
    return p


def _drop_dac(cmd: list[str]) -> list[str]:
    """Root reads mode-0 files; the unit runs unprivileged. Without CAP_DAC_OVERRIDE and
    CAP_DAC_READ_SEARCH (setpriv, util-linux) root sees the permission error too."""
    if os.geteuid() == 0 and shutil.which("setpriv"):
        return ["setpriv", "--bounding-set", "-dac_override,-dac_read_search", *cmd]
    return cmd


FILE_KINDS = ["directory", "binary", "latin1", "unreadable", "missing", "empty", "invalid toml"]


@pytest.mark.unit
@pytest.mark.parametrize("kind", FILE_KINDS)
def test_bad_file_in_process(tmp_path, kind):
    p = _bad_file(kind, tmp_path)
    err = io.StringIO()
    if kind == "unreadable" and os.geteuid() == 0:
        pytest.skip("root reads mode-0 files; test_bad_file_real_cli runs it without CAP_DAC_OVERRIDE")
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = cli.run(["check-config", str(p)])
    assert_rejected(rc, err.getvalue(), str(p))


@pytest.mark.service
@pytest.mark.parametrize("cmd", ["check-config", "run", "replay"])
@pytest.mark.parametrize("kind", ["directory", "binary", "unreadable"])
def test_bad_file_real_cli(tmp_path, cmd, kind):
    tmp_path.chmod(0o755)
    p = _bad_file(kind, tmp_path)
    args = {"check-config": [str(p)], "run": ["--config", str(p)],
            "replay": ["--config", str(p), "--out", str(tmp_path / "t.jsonl"), str(tmp_path / "none.mp4")]}[cmd]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    full = [sys.executable, "-m", "rspu", cmd, *args]
    r = subprocess.run(_drop_dac(full) if kind == "unreadable" else full, capture_output=True,
                       text=True, timeout=120, env=env, cwd="/")
    assert_rejected(r.returncode, r.stderr, str(p))


@pytest.mark.service
@pytest.mark.parametrize("cmd", ["run", "replay"])
def test_site_config_without_camera_real_cli(tmp_path, cmd):
    raw = copy.deepcopy(BASE)
    del raw["camera"]
    p = tmp_path / "site.toml"
    p.write_text(config.dumps_toml(raw))
    args = ["--config", str(p)] + (["--out", str(tmp_path / "t.jsonl"), str(tmp_path / "none.mp4")]
                                   if cmd == "replay" else [])
    r = _rspu(cmd, *args)
    assert_rejected(r.returncode, r.stderr, "camera")


# ----------------------------------------------------------------------------- in bounds = runs
# A config check-config accepts must run: any value inside a field's declared bounds (its
# extremes included), alone or with others, either is refused with a key path by the rules
# between keys (rspu.config.checks) or runs the per-frame core without an exception and in
# bounded time. The sections the core does not read are exercised by the service tests.
CORE_SECTIONS = ("background", "detection", "localisation", "tracking", "roi", "interpret")
CORE_NUMERIC = [(p, t) for p, t in NUMERIC if p[0] in CORE_SECTIONS]
CORE_SIZE = 160
CORE_FRAMES = 12
CORE_SECONDS = 60.0  # far above what 12 frames at 160x160 cost with any accepted value


def _core_base() -> dict:
    import msgspec

    raw = msgspec.to_builtins(config.Config())
    s = CORE_SIZE / 960
    raw["camera"].update(width=CORE_SIZE, height=CORE_SIZE,
                         K=[[310.0 * s, 0.0, (CORE_SIZE - 1) / 2],
                            [0.0, 310.0 * s, (CORE_SIZE - 1) / 2], [0.0, 0.0, 1.0]])
    raw["background"]["bootstrap_frames"] = 3
    return raw


def _in_bounds(t, draw):
    integer = isinstance(t, mi.IntType)
    lo = t.ge if t.ge is not None else (t.gt + (1 if integer else max(abs(t.gt) * 1e-6, 1e-9)))
    hi = t.le if t.le is not None else t.lt - (1 if integer else 1e-9)
    if integer:
        return draw(st.one_of(st.sampled_from([int(lo), int(hi)]), st.integers(int(lo), int(hi))))
    return draw(st.one_of(st.sampled_from([float(lo), float(hi)]),
                          st.floats(float(lo), float(hi), allow_nan=False)))


@st.composite
def in_bounds_case(draw):
    picks = draw(st.lists(st.sampled_from(CORE_NUMERIC), min_size=1, max_size=3,
                          unique_by=lambda x: x[0]))
    raw = _core_base()
    raw["interpret"]["enabled"] = draw(st.booleans())
    raw["background"]["method"] = draw(st.sampled_from(["cascade", "cascade", "mog2", "knn"]))
    chosen = {}
    for path, t in picks:
        v = _in_bounds(t, draw)
        chosen[dotted(path)] = v
        cur = raw
        for k in path[:-1]:
            cur = cur.setdefault(k, {})
        cur[path[-1]] = v
    return raw, chosen


def _frames():
    import cv2
    import numpy as np

    n = CORE_SIZE
    base = np.full((n, n, 3), 70, np.uint8)
    cv2.circle(base, (n // 2, n // 2), int(n * 0.45), (120, 125, 120), -1)
    for i in range(CORE_FRAMES):
        f = base.copy()
        x = int(n * 0.2 + i * n * 0.04)
        cv2.rectangle(f, (x, n // 2 - n // 24), (x + n // 12, n // 2 + n // 24), (40, 40, 200), -1)
        yield i, f


@pytest.mark.slow  # a sweep: ~45 s here
@settings(max_examples=80, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(in_bounds_case())
def test_accepted_config_runs_the_core(case):
    import time

    from rspu.pipeline import Pipeline

    raw, chosen = case
    try:
        cfg = config.from_dict(raw)
    except config.ConfigError as e:  # a rule between keys: refused, and it says which key
        assert e.path and any(e.path.split("[")[0] in k or k in e.path for k in chosen) \
            or e.path.startswith(("detection", "localisation", "background", "tracking", "roi",
                                  "interpret", "worker")), (chosen, str(e))
        return
    t0 = time.monotonic()
    pipe = Pipeline(cfg)
    for seq, frame in _frames():
        pipe.process(frame, seq, seq * 100_000_000)
    assert time.monotonic() - t0 < CORE_SECONDS, (chosen, time.monotonic() - t0)


def _extremes():
    for path, t in CORE_NUMERIC:
        integer = isinstance(t, mi.IntType)
        lo = t.ge if t.ge is not None else t.gt + (1 if integer else max(abs(t.gt) * 1e-6, 1e-9))
        hi = t.le if t.le is not None else t.lt - (1 if integer else 1e-9)
        for v in (lo, hi):
            yield pytest.param(path, int(v) if integer else float(v), id=f"{dotted(path)}={v:g}")


@pytest.mark.slow  # ~200 runs of the core: ~45 s here
@pytest.mark.parametrize("path,value", list(_extremes()))
def test_every_core_field_at_both_ends_runs(path, value):
    """The deterministic half of the above: each field alone at its lowest and highest value."""
    import time

    from rspu.pipeline import Pipeline

    raw = _core_base()
    raw["interpret"]["enabled"] = path[0] == "interpret"
    cur = raw
    for k in path[:-1]:
        cur = cur.setdefault(k, {})
    cur[path[-1]] = value
    try:
        cfg = config.from_dict(raw)
    except config.ConfigError as e:
        assert e.path, str(e)  # a rule between keys refused it, naming the key
        return
    t0 = time.monotonic()
    pipe = Pipeline(cfg)
    for seq, frame in _frames():
        pipe.process(frame, seq, seq * 100_000_000)
    assert time.monotonic() - t0 < CORE_SECONDS, time.monotonic() - t0


# ----------------------------------------------------------------------------- absurd cameras
# A camera that cannot be a roadside fisheye is an error naming the key and the check (rspu
# check-config, in process; run and replay use the same check): the height of its centre above
# the road (2-50 m), the optical axis at the ground, fx within 10x of what the image size allows;
# every other camera either passes or is refused naming camera.D / camera (the lens and the
# picture of the scored disc). With --force it is accepted, with a warning.
def _camera_raw(height: float, fx: float, tilt_deg: float, k1: float) -> dict:
    import numpy as np

    raw = copy.deepcopy(BASE)
    w = raw["camera"]["width"]
    cx = (w - 1) / 2
    raw["camera"]["K"] = [[fx, 0.0, cx], [0.0, fx, (raw["camera"]["height"] - 1) / 2],
                          [0.0, 0.0, 1.0]]
    raw["camera"]["D"] = [k1, 0.0, 0.0, 0.0]
    a = math.radians(180.0 - tilt_deg)  # rotation about x: 180 deg = looking straight down
    R = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])
    C = np.array([0.0, 0.0, height])
    raw["camera"]["rvec"] = [a, 0.0, 0.0]
    raw["camera"]["tvec"] = [float(x) for x in -R @ C]
    return raw


@pytest.mark.unit
@settings(max_examples=80, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.floats(-1.0, 5.0), st.floats(-4.0, 4.0), st.floats(0.0, 180.0), st.floats(-2.0, 2.0))
def test_absurd_camera_is_an_error_naming_the_check(log_h, log_f, tilt, k1):
    w = BASE["camera"]["width"]
    f_eq = min(w, BASE["camera"]["height"]) / math.pi
    height, fx = 10.0 ** log_h, f_eq * 10.0 ** log_f
    raw = _camera_raw(height, fx, tilt, k1)
    rc, err = check(raw)
    if height <= 0.5:  # below the road (or on it): the schema's own check
        assert_rejected(rc, err, "camera.tvec")
        return
    bad_height = not 2.0 <= height <= 50.0
    bad_tilt = tilt > 75.0
    bad_fx = not f_eq / 10 <= fx <= f_eq * 10
    if bad_height or bad_tilt or bad_fx:
        keys = (["camera.tvec"] if bad_height else []) + (["camera.rvec"] if bad_tilt else []) \
            + (["camera.K"] if bad_fx else [])
        assert_rejected(rc, err, *keys)
        assert "--force" in err
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "site.toml"
            p.write_text(config.dumps_toml(raw))
            e2 = io.StringIO()
            with contextlib.redirect_stderr(e2), contextlib.redirect_stdout(io.StringIO()):
                assert cli.run(["check-config", str(p), "--force"]) == 0
            assert "warning (--force)" in e2.getvalue()
    elif rc != 0:
        assert_rejected(rc, err, "camera.D", "camera:")


ABSURD_CAMERAS = {  # the issue's cameras
    "10 km above the road": ({"tvec": [0.0, 0.0, 10000.0]}, "camera.tvec", "10000.0 m above"),
    "fx = 1e-9": ({"K": [[1e-9, 0.0, 479.5], [0.0, 1e-9, 479.5], [0.0, 0.0, 1.0]]}, "camera.K",
                  "fx = 1e-09"),
    "fx = 1e9": ({"K": [[1e9, 0.0, 479.5], [0.0, 1e9, 479.5], [0.0, 0.0, 1.0]]}, "camera.K",
                 "fx = 1e+09"),
    "looking at the sky": ({"rvec": [0.0, 0.0, 0.0], "tvec": [0.0, 0.0, -9.5]}, "camera.rvec",
                           "looks at the sky"),
    "huge distortion": ({"D": [10.0, 10.0, 10.0, 10.0]}, "camera.D", "not a lens"),
    "lens folding back": ({"D": [-0.2, 0.0, 0.0, 0.0]}, "camera.D", "fold the lens back"),
}


@pytest.mark.unit
@pytest.mark.parametrize("name", list(ABSURD_CAMERAS))
def test_the_issues_absurd_cameras(name):
    patch, key, says = ABSURD_CAMERAS[name]
    raw = copy.deepcopy(BASE)
    raw["camera"].update(patch)
    rc, err = check(raw)
    assert_rejected(rc, err, key)
    assert says in err, err
