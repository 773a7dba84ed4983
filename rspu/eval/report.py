"""The printed form of the scores: the ``rspu eval`` report, and the one-row summaries that
``rspu bench`` and the suites put side by side."""

from __future__ import annotations

import math

import numpy as np

from .tracking import DIFFICULTY_CLASSES

SUMMARY_COLUMNS = (  # key, header, format
    ("mota", "MOTA", "6.3f"), ("idf1", "IDF1", "5.3f"), ("err_mean", "err", "5.2f"),
    ("err_p95", "p95", "5.2f"), ("stopped_r", "stopR", "5.3f"), ("moving_r", "movR", "5.3f"),
    ("pixel_f", "pixF", "5.3f"), ("queued_r", "queuR", "5.3f"), ("isolated_r", "isoR", "5.3f"),
    ("dark_r", "darkR", "5.3f"), ("long_shadow_r", "shdR", "5.3f"), ("far_r", "farR", "5.3f"),
)


def summary_row(tracking: dict | None, pixels: dict | None = None) -> dict:
    """The headline numbers of one scored run, flat (None where not measured)."""
    t, px = tracking or {}, pixels or {}
    cl = t.get("classes", {})

    def rec(c):
        return (cl.get(c) or {}).get("recall")

    return {"mota": t.get("mota"), "idf1": t.get("idf1"),
            "err_mean": (t.get("error_m") or {}).get("mean"),
            "err_p95": (t.get("error_m") or {}).get("p95"),
            "stopped_r": (t.get("stopped") or {}).get("recall"),
            "moving_r": (t.get("moving") or {}).get("recall"),
            "pixel_f": px.get("f_measure"),
            **{f"{c}_r": rec(c) for c in DIFFICULTY_CLASSES},
            "heading_p95_deg": (t.get("heading_error_deg") or {}).get("p95"),
            "speed_err_mps": (t.get("speed_error_mps") or {}).get("mean")}


def format_summary(rows: list[tuple[str, dict]], label: str = "") -> str:
    """Rows of :func:`summary_row` as one fixed-width table."""
    w = max([len(label)] + [len(n) for n, _ in rows]) + 1
    widths = [int(fmt.split(".")[0]) for _, _, fmt in SUMMARY_COLUMNS]
    hdr = f"{label:<{w}}" + " ".join(f"{h:>{wd}}" for (_, h, _), wd in zip(SUMMARY_COLUMNS, widths))
    out = [hdr]
    for name, r in rows:
        cells = []
        for (k, _, fmt), wd in zip(SUMMARY_COLUMNS, widths):
            v = r.get(k)
            cells.append(f"{'-':>{wd}}" if v is None or (isinstance(v, float) and math.isnan(v))
                         else format(v, fmt))
        out.append(f"{name:<{w}}" + " ".join(cells))
    return "\n".join(out)


def mean_rows(rows: list[dict]) -> dict:
    """Column means over rows (ignoring None)."""
    out = {}
    for k, _, _ in SUMMARY_COLUMNS:
        v = [r[k] for r in rows if r.get(k) is not None]
        out[k] = float(np.mean(v)) if v else None
    return out


def _f(v: float | None, nd: int = 3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _format_classes(t: dict) -> list[str]:
    cl = t.get("classes")
    if not cl or not any(v["gt"] for v in cl.values()):
        return []
    pr = t["params"]
    names = {"queued": "queued (region with others)", "isolated": "isolated",
             "dark": f"dark (luma < {pr.get('dark_luma', 50):g})",
             "long_shadow": f"long shadow (> {pr.get('long_shadow_m', 5):g} m)",
             "far": f"far (> {pr.get('far_m', 40):g} m)"}
    cells = [f"{names[c]} {_f(v['recall'])} ({v['matched']}/{v['gt']})" for c, v in cl.items()]
    return ["  recall by difficulty: " + ", ".join(cells[:2]) + ",", "    " + ", ".join(cells[2:])]


def _format_motion(t: dict) -> list[str]:
    """Heading and speed error of the matched pairs (results from before these were scored
    have neither)."""
    h, v = t.get("heading_error_deg"), t.get("speed_error_mps")
    if h is None or v is None:
        return []
    return [f"  heading error p95 {_f(h['p95'], 1)} deg ({h['n']} matched pairs moving faster "
            f"than {h['min_speed_mps']:g} m/s), speed error mean {_f(v['mean'], 2)} m/s "
            f"({v['n']} matched pairs)"]


def format_whole_steady(res: dict) -> str:
    """Whole clip next to the steady state (``res['steady']`` from :func:`run_eval`)."""
    st = res.get("steady")
    if not st:
        return ""
    rows = [("whole clip", summary_row(res.get("tracking"), res.get("pixels")))]
    if st.get("first_seq") is None:
        return (f"Steady state (from {st['from_s']:g} s): the clip is shorter; score a longer "
                "clip (the standard scenes: --seconds 120)")
    rows.append((f"from {st['from_s']:g} s", summary_row(st.get("tracking"), st.get("pixels"))))
    return (f"Whole clip vs steady state (from {st['from_s']:g} s = frame {st['first_seq']})\n"
            + format_summary(rows))


def format_report(res: dict) -> str:
    out: list[str] = []
    t = res.get("tracking")
    if t:
        pr = t["params"]
        out += [f"Tracking (CLEAR-MOT on the road plane, gate {pr['gate_m']:g} m, range "
                f"{pr['range_m']:g} m, visible >= {pr['min_visible_px']:g} px)",
                *([f"  COVERAGE: {t['scored_note']}"] if t.get("scored_note") else []),
                f"  frames {t['frames']}   GT {t['gt']}   TP {t['tp']}   FP {t['fp']}   "
                f"FN {t['fn']}   IDSW {t['idsw']}   (don't-care matches {t['dontcare_matches']})",
                f"  MOTA {_f(t['mota'])}   MOTP {_f(t['motp_m'])} m   IDF1 {_f(t['idf1'])}   "
                f"IDP {_f(t['idp'])}   IDR {_f(t['idr'])}   precision {_f(t['precision'])}   "
                f"recall {_f(t['recall'])}",
                f"  trajectories {t['trajectories']}: mostly tracked {t['mostly_tracked']}, "
                f"partially {t['partially_tracked']}, mostly lost {t['mostly_lost']}",
                f"  recall of stopped vehicles (>= {pr['stopped_s']:g} s) "
                f"{_f(t['stopped']['recall'])} ({t['stopped']['matched']}/{t['stopped']['gt']}),"
                f" of moving (>= {pr['moving_mps']:g} m/s) {_f(t['moving']['recall'])} "
                f"({t['moving']['matched']}/{t['moving']['gt']})",
                *_format_classes(t),
                *_format_motion(t),
                "",
                "Positioning error (m) of matched pairs, by ground distance from the pole",
                f"  {'range':>10} {'n':>7} {'mean':>7} {'median':>7} {'p95':>7} {'max':>7}"]
        rows = [(f"{b['lo_m']:g}-{b['hi_m']:g} m", b) for b in t["error_by_range"]]
        rows.append(("all", t["error_m"]))
        for name, b in rows:
            out.append(f"  {name:>10} {b['n']:>7} {_f(b['mean']):>7} {_f(b['median']):>7} "
                       f"{_f(b['p95']):>7} {_f(b['max']):>7}")
        if t["track_batches_ignored"]:
            out.append(f"  ({t['track_batches_ignored']} track batches had no GT frame; ignored)")
    px = res.get("pixels")
    if px:
        if out:
            out.append("")
        out += [f"Pixels (CDnet 2014 rules, frames {px['first']}-{px['last']}, {px['frames']} scored)",
                f"  TP {px['tp']}   FP {px['fp']}   TN {px['tn']}   FN {px['fn']}",
                f"  precision {_f(px['precision'], 4)}   recall {_f(px['recall'], 4)}   "
                f"FPR {_f(px['fpr'], 4)}   FNR {_f(px['fnr'], 4)}   PWC {_f(px['pwc'], 4)}   "
                f"F-measure {_f(px['f_measure'], 4)}"]
    return "\n".join(out)
