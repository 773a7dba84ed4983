"""``[tracking]`` and its subsections: the multi-object tracker."""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta

from .base import NonNeg, NonNegInt, Pos, PosInt, Section, Unit, doc


class MotionConfig(Section):
    """The IMM filter's models (rspu.track.kalman) and a new track's prior."""

    imm_models: Annotated[Literal["cv2", "cv_ca", "cv2_ca", "zv_cv_ca", "zv_cv2_ca"],
                          doc("model set: quiet CV + manoeuvring CV and/or CA, optionally "
                              "zero-velocity")] = "zv_cv2_ca"
    process_noise_low: Annotated[Pos, Meta(le=50.0),
                                 doc("acceleration std of the quiet CV model (cruise, "
                                     "stopped) (m/s^2)")] = 0.15
    process_noise: Annotated[Pos, Meta(le=100.0),
                             doc("acceleration std of the manoeuvring CV model "
                                 "(m/s^2)")] = 2.0
    jerk_noise: Annotated[Pos, Meta(le=1000.0),
                          doc("jerk std of the constant-acceleration model (m/s^3)")] = 3.0
    zv_noise: Annotated[Pos, Meta(le=10.0), doc("position random walk of the zero-velocity model "
                                 "(m/sqrt(s))")] = 0.05
    zv_entry_speed_mps: Annotated[Pos, Meta(le=50.0),
                                  doc("switching into the ZV model fades out above this "
                                      "speed")] = 1.0
    imm_switch_rate: Annotated[Pos, Meta(le=100.0),
                               doc("model switches per second (IMM transition "
                                   "matrix)")] = 0.5
    init_speed_sigma_mps: Annotated[Pos, Meta(le=100.0),
                                    doc("velocity prior std of a new track")] = 10.0
    init_accel_sigma_mps2: Annotated[Pos, Meta(le=100.0),
                                     doc("acceleration prior std of a new track (CA "
                                         "model)")] = 2.0


class MeasurementConfig(Section):
    """How far a detection's own covariance is trusted."""

    meas_sigma_m: Annotated[Pos, Meta(le=100.0),
                            doc("position sigma used when a detection's covariance is "
                                "missing or invalid")] = 0.4
    meas_floor_m: Annotated[NonNeg, Meta(le=100.0),
                            doc("added (in quadrature) to every detection's sigma")] = 0.1
    meas_cov_scale: Annotated[Pos, Meta(le=1000.0),
                              doc("multiplies Detection.cov (> 1 if the localiser is "
                                  "over-confident)")] = 1.0
    meas_cov_adapt_max: Annotated[float, Meta(le=1000.0), Meta(ge=1.0),
                                  doc("learn an extra scale up to this from settled tracks "
                                      "(1 = off)")] = 10.0


class GatesConfig(Section):
    """Association: which detection may update which track (rspu.track.assign)."""

    gate_m: Annotated[Pos, Meta(le=100.0),
                      doc("Euclidean gate (m), widened by the prediction's sigma")] = 4.0
    gate_growth_max_m: Annotated[NonNeg, Meta(le=100.0),
                                 doc("largest widening of gate_m by 3 sigma of the "
                                     "predicted position (m)")] = 4.0
    gate_chi2: Annotated[Pos, Meta(le=1000.0),
                         doc("Mahalanobis gate, 2 dof (13.8 = 99.9 %)")] = 13.8
    tentative_gate_chi2: Annotated[Pos, Meta(le=1000.0),
                                   doc("tighter gate for tentative tracks (9.21 = 99 %): "
                                       "keeps clutter out")] = 9.21
    size_cost: Annotated[NonNeg, Meta(le=1000.0),
                         doc("weight of the (log length/width ratio)^2 term in the "
                             "cost")] = 1.0
    max_speed_mps: Annotated[NonNeg, Meta(le=150.0),
                             doc("plausibility gate for tentative tracks; 1.5 x this "
                                 "deletes a track (0 = off)")] = 30.0


class LifecycleConfig(Section):
    """Confirmation and deletion."""

    confirm_hits: Annotated[PosInt, Meta(le=1000),
                            doc("hits that confirm a tentative track...")] = 3
    confirm_window_s: Annotated[Pos, Meta(le=3600.0),
                                doc("...within this time of its first hit")] = 1.0
    tentative_max_misses: Annotated[NonNegInt, Meta(le=1000),
                                    doc("consecutive misses a tentative track "
                                        "survives")] = 1
    max_lost_s: Annotated[Pos, Meta(le=3600.0),
                          doc("a confirmed track unseen this long is deleted")] = 2.0
    max_lost_stopped_s: Annotated[Pos, Meta(le=86_400.0),
                                  doc("longer patience for stopped tracks (their blob "
                                      "fades into the background)...")] = 10.0
    stopped_confirm_s: Annotated[NonNeg, Meta(le=3600.0),
                                 doc("...that have been stopped at least this long")] = 2.0


class CoastConfig(Section):
    """Tracks without a detection this frame."""

    coast_s: Annotated[NonNeg, Meta(le=3600.0),
                       doc("confirmed tracks are still reported this long after their "
                           "last hit...")] = 0.5
    coast_max_sigma_m: Annotated[Pos, Meta(le=1000.0),
                                 doc("...if their predicted position sigma is below this "
                                     "(m)")] = 2.0
    coast_damp_s: Annotated[Pos, Meta(le=3600.0),
                            doc("velocity time constant while coasting, for slow "
                                "tracks")] = 0.5
    coast_damp_below_mps: Annotated[NonNeg, Meta(le=150.0),
                                    doc("tracks slower than this (or stopped) are damped "
                                        "while coasting")] = 2.0


class SpawnConfig(Section):
    """New tracks from leftover detections, and duplicates of one vehicle."""

    spawn_min_dist_m: Annotated[NonNeg, Meta(le=100.0),
                                doc("no new track this close to a track updated this "
                                    "frame")] = 2.0
    spawn_footprint_margin_m: Annotated[float, Meta(ge=-100.0, le=100.0),
                                        doc("...nor inside its footprint + this margin "
                                            "(< 0 = off)")] = 0.3
    merge_after_s: Annotated[NonNeg, Meta(le=3600.0),
                             doc("a track inside an older one's footprint this long is "
                                 "deleted (0 = never)")] = 1.0


class StateConfig(Section):
    """Reported speed, size and the stopped flag."""

    stopped_speed_mps: Annotated[NonNeg, Meta(le=50.0),
                                 doc("a track slower than this is stopped")] = 0.5
    stopped_hysteresis: Annotated[float, Meta(ge=1.0, le=100.0),
                                  doc("a stopped track moves again above "
                                                    "this x stopped_speed_mps")] = 2.0
    speed_ema: Annotated[Unit, doc("EMA weight of the newest speed")] = 0.5
    size_ema: Annotated[Unit, doc("EMA weight of the newest length/width")] = 0.2


class HeadingConfig(Section):
    """Reported heading: velocity direction, or the footprint yaw of a track that never moved."""

    heading_min_speed_mps: Annotated[NonNeg, Meta(le=150.0),
                                     doc("heading from velocity only above this "
                                         "speed...")] = 1.0
    heading_max_sigma_deg: Annotated[Pos, Meta(le=180.0),
                                     doc("...and only if the velocity's direction sigma is "
                                         "below this")] = 25.0
    heading_sigma_ref_deg: Annotated[Pos, Meta(le=180.0),
                                     doc("direction sigmas above this only partly update "
                                         "the heading")] = 6.0
    # only for a localiser whose yaw is measured independently of the heading prior it is given
    yaw_fuse: Annotated[Unit, doc("weight of a footprint-yaw correction of the velocity heading "
                                  "(0 = off)")] = 0.0
    yaw_fuse_ema: Annotated[Unit, doc("EMA weight of the newest yaw residual")] = 0.5
    yaw_fuse_gate_deg: Annotated[float, Meta(ge=0.0, le=90.0),
                                 doc("yaw residuals larger than this are ignored")] = 30.0
    yaw_ema: Annotated[Unit, doc("EMA weight of the newest footprint yaw (tracks that never "
                                 "moved)")] = 0.3


class TrackingConfig(Section):
    """Multi-object tracker (rspu.track): IMM Kalman (CV/CA/ZV models) + cascaded Hungarian."""

    motion: MotionConfig = MotionConfig()
    measurement: MeasurementConfig = MeasurementConfig()
    gates: GatesConfig = GatesConfig()
    lifecycle: LifecycleConfig = LifecycleConfig()
    coast: CoastConfig = CoastConfig()
    spawn: SpawnConfig = SpawnConfig()
    state: StateConfig = StateConfig()
    heading: HeadingConfig = HeadingConfig()
