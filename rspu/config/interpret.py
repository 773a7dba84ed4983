"""``[interpret]``: the scene interpreter's settings (rspu.interpret)."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta, field

from .base import NonNeg, Pos, PosInt, Section, Unit, doc


class InterpretConfig(Section):
    """Scene interpreter: merged regions -> the vehicles that explain them (rspu.interpret)."""

    enabled: Annotated[bool, doc("run the interpreter between detection and tracking (off by "
                                 "default: ~25 ms per frame on the dense scene for a MOTA gain "
                                 "within noise; see docs/results.md)")] = False
    cell_m: Annotated[float, Meta(ge=0.05, le=1.0),
                      doc("road-plane raster resolution (m per cell)")] = 0.2
    range_m: Annotated[Pos, Meta(le=500.0),
                       doc("raster half-size around the pole foot (the scored range + "
                           "margin, m)")] = 62.0
    budget_evals: Annotated[PosInt, Meta(le=100_000),
                            doc("hypothesis-set evaluations per frame (a deterministic "
                                "search budget)")] = 60
    budget_ms: Annotated[Pos, Meta(le=5000.0),
                         doc("safety net on the search's wall time per frame (ms); far "
                             "above budget_evals' cost so results stay deterministic")] = 1000.0
    vehicle_cost: Annotated[NonNeg, Meta(le=100.0),
                            doc("each new vehicle pays this fraction of its footprint's "
                                "raster weight")] = 0.5
    overlap_cost: Annotated[NonNeg, Meta(le=1000.0),
                            doc("cost of footprints overlapping on the ground (per "
                                "fraction of the smaller one)")] = 4.0
    yaw_cost: Annotated[NonNeg, Meta(le=1000.0),
                        doc("cost per radian of yaw off the lane field")] = 0.5
    shadow_as_vehicle: Annotated[Unit, doc("mismatch cost of an observed shadow cell rendered "
                                           "as vehicle (dark vehicles)")] = 0.4
    seed_support: Annotated[Unit, doc("a track's predicted box must be this much vehicle to be "
                                      "fitted and kept")] = 0.6
    chains: Annotated[bool, doc("fill unexplained vehicle pixels with lane-axis chains of "
                                "vehicles (off: it filled cloud-shadow regions with cars)")] = False
    chain_support: Annotated[Unit, doc("a proposed chain vehicle's silhouette must be this much "
                                       "vehicle")] = 0.8
    dark_vehicles: Annotated[bool, doc("fit tracks predicted onto shadow-only pixels (dark "
                                       "vehicles taken for shadow; off: it kept tracks alive "
                                       "on cast shadows)")] = False
    evidence_horizon_s: Annotated[NonNeg, Meta(le=3600.0),
                                  doc("a moving track with no vehicle pixels where it is "
                                      "predicted is dropped after this (s)")] = 0.5
    sun_enu: Annotated[list[float], doc("fixed unit vector to the sun (ENU); empty: learn it "
                                        "online")] = field(default_factory=list)
    learn_sun: Annotated[bool, doc("learn the sun direction from isolated moving vehicles' "
                                   "shadows")] = True
    lanes: Annotated[list[list[list[float]]], doc("optional lane polylines [[x, y], ...] in ENU "
                                                  "metres, in driving order")] = field(
        default_factory=list)
