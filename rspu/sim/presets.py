"""Scene presets for ``rspu simulate``: camera pose, lens, traffic, light and nuisance levels.

Each preset is a hard case a real pole camera meets (dusk, moving cloud shadows, dense queues,
a tall tilted pole with a stronger lens, a low pole). Values are plain data so tests and the
renderer can override single fields with ``dataclasses.replace``.
"""

from __future__ import annotations

from dataclasses import dataclass, field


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
    tint_end: tuple[float, float, float] = (1.0, 1.0, 1.0)  # BGR multiplier at the end
    # nuisances
    noise_sigma: float = 2.5
    trees: int = 14
    sway_amp_m: float = 0.35
    extra: dict = field(default_factory=dict)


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
    ]
}


def get(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}") from None
