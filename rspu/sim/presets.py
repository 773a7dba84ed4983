"""Scene presets for ``rspu simulate``: camera pose, lens, traffic, light and nuisance levels.

Each preset is a hard case a real pole camera meets (dusk, moving cloud shadows, dense queues,
a tall tilted pole with a stronger lens, a low pole). Values are plain data so tests and the
renderer can override single fields with ``dataclasses.replace``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    # camera
    height_m: float = 9.5
    yaw_deg: float = 12.0  # rotation of the image about the vertical
    tilt_deg: float = 1.0  # optical axis away from straight down
    tilt_azimuth_deg: float = 0.0  # direction of the tilt (rotation axis in the camera x-y plane)
    fx: float = 295.0  # r ~ f theta: theta = pi/2 at r ~ 470 px
    D: tuple[float, float, float, float] = (0.01, -0.002, 0.001, -0.0002)
    width: int = 960
    height: int = 960
    fov_deg: float = 186.0  # image circle
    fps: float = 10.0
    # intersection geometry: centre relative to the pole foot (ENU metres)
    centre_e: float = -6.0
    centre_n: float = 5.0
    lanes: int = 3  # per direction
    road_len_m: float = 125.0  # road half-length from the intersection centre
    # traffic
    arrivals_per_lane_h: float = 170.0  # Poisson arrivals per approach lane per hour
    class_mix: tuple[float, float, float, float] = (0.72, 0.14, 0.08, 0.06)  # car van truck bus
    turn_frac: float = 0.3  # share of turning vehicles in the inner / outer lane
    green_through_s: float = 17.0
    green_left_s: float = 9.0
    amber_s: float = 3.0
    all_red_s: float = 2.0
    warmup_s: float = 100.0  # traffic simulated before frame 0 so the roads are populated
    # light
    sun: bool = True
    sun_azimuth_deg: float = 215.0  # clockwise from north
    sun_elevation_deg: float = 38.0
    ambient: float = 0.5  # share of light that is not direct sun (what shadows keep)
    cloud_strength: float = 0.35  # how much a cloud blocks the direct sun (0 none .. 1 all)
    cloud_cover: float = 0.35  # fraction of the sky covered
    cloud_scale_m: float = 90.0
    wind_mps: tuple[float, float] = (4.0, 1.5)  # cloud drift (ENU m/s)
    brightness_end: float = 1.0  # global brightness at the clip end (dusk ramps down)
    brightness_start: float = 1.0  # global brightness at the clip start
    tint_end: tuple[float, float, float] = (1.0, 1.0, 1.0)  # BGR multiplier at the end
    # nuisances
    noise_sigma: float = 2.5
    trees: int = 14
    sway_amp_m: float = 0.35
    extra: dict = field(default_factory=dict)
    # harder traffic (defaults keep the original presets' scenes byte for byte)
    jam_gap_m: float = 2.0  # IDM standstill gap between queued vehicles (bumper to bumper)
    dark_frac: float = 0.0  # extra share of vehicles painted a dark colour (body luma < 45)
    # vehicle looks (the defaults draw every vehicle as the original box)
    model_frac: float = 0.0  # share of vehicles drawn as lofted models (rspu.sim.vehicles)
    crop_frac: float = 0.0  # share of cars wearing a real drone photo (needs a car bank)
    palette: str = "box"  # "real": paint from vehicles.REAL_PALETTE (many dark, white, grey)
    # traffic at frame 0: True = every entry lane holds a standing queue at an all-red, with
    # free-flowing vehicles behind it (instead of only what the warm-up left)
    queue_start: bool = False
    # ground
    asphalt_bgr: tuple[float, float, float] = (93.0, 95.0, 97.0)  # carriageway base colour
    grass_bgr: tuple[float, float, float] = (62.0, 118.0, 96.0)  # verges
    road_detail: float = 0.0  # strength of real asphalt texture (needs a road plate)


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in [
        Preset("default", "9.5 m pole at a corner, moderate traffic, sun shadows, a few clouds"),
        Preset("dusk", "light ramps down ~50 % over the clip and turns warm; more sensor noise",
               sun_elevation_deg=14.0, sun_azimuth_deg=250.0, ambient=0.6,
               brightness_end=0.48, tint_end=(0.8, 0.92, 1.05), noise_sigma=3.5,
               cloud_cover=0.2),
        Preset("cloudy", "strong moving cloud shadows, no hard sun shadows", sun=False,
               ambient=0.35, cloud_strength=1.0, cloud_cover=0.5, cloud_scale_m=70.0,
               wind_mps=(7.0, 3.0)),
        Preset("dense", "heavy traffic: long queues on every approach",
               arrivals_per_lane_h=300.0, green_through_s=22.0, green_left_s=8.0,
               centre_e=-4.0, centre_n=-3.0),
        Preset("tall", "11 m pole, yaw 35 deg, tilt 3 deg, stronger distortion",
               height_m=11.0, yaw_deg=35.0, tilt_deg=3.0, tilt_azimuth_deg=40.0, fx=312.0,
               D=(-0.045, 0.012, -0.004, 0.0006), centre_e=8.0, centre_n=7.0),
        Preset("low", "8 m pole near the intersection centre, 2 lanes per direction",
               height_m=8.0, yaw_deg=-20.0, tilt_deg=2.0, lanes=2, centre_e=-2.5, centre_n=-3.0,
               fx=287.0, D=(0.03, -0.006, 0.0015, -0.0002), arrivals_per_lane_h=220.0),
        # the hard cases (queues of ten or more, dark vehicles, long shadows)
        Preset("queues", "noon, queues of ten or more bumper to bumper in three lanes",
               sun_elevation_deg=58.0, sun_azimuth_deg=170.0, yaw_deg=-28.0, tilt_deg=1.5,
               tilt_azimuth_deg=120.0, centre_e=-3.0, centre_n=-7.0, arrivals_per_lane_h=480.0,
               green_through_s=28.0, green_left_s=10.0, jam_gap_m=1.1, warmup_s=160.0,
               cloud_cover=0.15, dark_frac=0.08),
        Preset("dusk-low", "8 m pole at dusk: sun 9 deg, long shadows, dark vehicles, queues",
               height_m=8.0, yaw_deg=63.0, tilt_deg=2.5, tilt_azimuth_deg=300.0, fx=288.0,
               D=(0.028, -0.006, 0.0014, -0.0002), centre_e=-5.0, centre_n=2.0,
               sun_elevation_deg=9.0, sun_azimuth_deg=262.0, ambient=0.62,
               brightness_start=0.8, brightness_end=0.42, tint_end=(0.78, 0.9, 1.06),
               noise_sigma=4.0, cloud_cover=0.1, arrivals_per_lane_h=430.0,
               green_through_s=24.0, jam_gap_m=1.3, warmup_s=160.0, dark_frac=0.2),
    ]
}

# lens families of the fixed presets (distortion coefficients of r(theta)): random sites scale one
_LENSES = ((0.01, -0.002, 0.001, -0.0002), (-0.045, 0.012, -0.004, 0.0006),
           (0.03, -0.006, 0.0015, -0.0002))
TIMES_OF_DAY = ("noon", "afternoon", "dusk", "overcast", "low-sun")
RANDOM_VERSION = 2  # bump when random_preset draws differently (cached random scenes: see cache)


def random_preset(seed: int) -> Preset:
    """An unseen site drawn from ``seed``: nobody tuned on it, and training draws from the same
    distribution.

    Camera: pole 7-12 m, yaw anywhere, tilt 0-5 deg in any direction, fx 280-318 px, one of three
    lens families scaled by 0.6-1.4. Road: 2 or 3 lanes, the intersection centre up to 9 m from
    the pole foot, asphalt from dark to worn light grey, verges from green to dry. Traffic: light
    to saturated (250-520 vehicles per lane and hour, 1.0-2.0 m standstill gaps) and every entry
    lane queued at red at frame 0. Light: a time of day (seed mod 5: noon, afternoon, dusk with a
    5-15 deg sun and dark vehicles, overcast, low sun 5-15 deg in daylight), clouds, 0-24
    trees. Vehicles: a mix of boxes, models and real crops (shares drawn per site; crops need a
    car bank, else they are models), real paint with an extra dark share. Camera and encoder:
    exposure changes, blur, noise and H.264 at 250-4000 kbit/s (``extra["degrade"]``, see
    :mod:`rspu.sim.degrade`). The draw uses its own stream: the scene's traffic and texture
    still come from ``seed`` as usual.
    """
    from .degrade import draw as draw_degradation

    r = np.random.default_rng([int(seed), 0x5173])
    u = lambda a, b: float(r.uniform(a, b))  # noqa: E731
    lens = _LENSES[int(r.integers(len(_LENSES)))]
    k = u(0.6, 1.4)
    tod = TIMES_OF_DAY[int(seed) % len(TIMES_OF_DAY)]  # consecutive seeds cover every time
    tone = u(62.0, 150.0)  # asphalt: fresh and dark .. worn and light
    warm = u(-4.0, 6.0)
    dry = u(0.0, 1.0)  # verges: green .. dry
    box, model, crop = r.dirichlet([1.0, 3.0, 2.0])
    kw: dict = dict(
        height_m=u(7.0, 12.0), yaw_deg=u(-180.0, 180.0), tilt_deg=u(0.0, 5.0),
        tilt_azimuth_deg=u(0.0, 360.0), fx=u(280.0, 318.0),
        D=tuple(round(c * k, 6) for c in lens), centre_e=u(-9.0, 9.0), centre_n=u(-9.0, 9.0),
        lanes=int(r.choice([2, 3], p=[0.35, 0.65])), arrivals_per_lane_h=u(250.0, 520.0),
        green_through_s=u(15.0, 32.0), green_left_s=u(7.0, 12.0), turn_frac=u(0.15, 0.4),
        jam_gap_m=u(1.0, 2.0), dark_frac=u(0.0, 0.15), warmup_s=1.0, queue_start=True,
        trees=int(r.integers(0, 25)), sway_amp_m=u(0.2, 0.5), noise_sigma=u(1.5, 4.0),
        cloud_cover=u(0.0, 0.6), cloud_strength=u(0.2, 0.6), cloud_scale_m=u(50.0, 130.0),
        wind_mps=(u(-7.0, 7.0), u(-7.0, 7.0)), sun_azimuth_deg=u(0.0, 360.0),
        model_frac=float(model), crop_frac=float(crop), palette="real",
        asphalt_bgr=(tone - warm, tone, tone + warm * 0.6),
        grass_bgr=(62.0 - 22 * dry, 118.0 - 5 * dry, 96.0 + 50 * dry),
        road_detail=u(0.0, 1.2))
    # the image circle stays within the frame but for a sliver (as the fixed presets' lenses)
    th = np.radians(Preset.fov_deg / 2)
    r_edge = kw["fx"] * th * (1 + sum(c * th ** (2 * i + 2) for i, c in enumerate(kw["D"])))
    if r_edge > 515.0:
        kw["fx"] *= 515.0 / r_edge
    if tod == "noon":
        kw.update(sun_elevation_deg=u(45.0, 75.0), ambient=u(0.42, 0.55))
    elif tod == "afternoon":
        kw.update(sun_elevation_deg=u(20.0, 45.0), ambient=u(0.45, 0.58))
    elif tod == "low-sun":
        kw.update(sun_elevation_deg=u(5.0, 15.0), ambient=u(0.5, 0.62),
                  tint_end=(u(0.9, 0.97), u(0.95, 1.0), 1.03))
    elif tod == "dusk":
        b0 = u(0.65, 0.9)
        kw.update(sun_elevation_deg=u(5.0, 15.0), ambient=u(0.55, 0.65), brightness_start=b0,
                  brightness_end=b0 * u(0.45, 0.7), tint_end=(u(0.75, 0.85), u(0.88, 0.95), 1.05),
                  noise_sigma=u(3.5, 5.0), dark_frac=u(0.2, 0.35))
    else:
        kw.update(sun=False, ambient=u(0.32, 0.4), cloud_strength=u(0.8, 1.0),
                  cloud_cover=u(0.4, 0.7))
    deg = draw_degradation(r)
    desc = (f"random site {seed}: {kw['height_m']:.1f} m pole, yaw {kw['yaw_deg']:.0f}, tilt "
            f"{kw['tilt_deg']:.1f} deg, {kw['lanes']} lanes, {kw['arrivals_per_lane_h']:.0f} "
            f"veh/lane/h, {tod}, looks box/model/crop {box:.2f}/{model:.2f}/{crop:.2f}, "
            f"H.264 {deg.h264_kbps:.0f} kbit/s")
    return Preset(f"random-{seed}", desc, extra={"time_of_day": tod, "site_seed": int(seed),
                                                 "degrade": deg.to_dict()}, **kw)


def resolve(name: str, seed: int) -> Preset:
    """A named preset, or ``random`` (a site drawn from the seed, see :func:`random_preset`)."""
    if name == "random":
        return random_preset(seed)
    return get(name)


CHOICES = sorted(PRESETS) + ["random"]


def get(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}") from None
