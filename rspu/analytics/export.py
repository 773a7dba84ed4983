"""Count bins out: the JSON contract, the CSV traffic-count tools read, a plot by bin.

JSON (a contract): ``{"bins": [{"start_s", "end_s", "movements": {"<from>-><to>": {"<class>":
n}}, "incomplete"}], ...}``. CSV: one row per bin, ``Interval Start`` then one column per
approach x movement x class (``S Left light``, ``S Thru heavy``, ...; the layout of turning-
movement count sheets: per approach Left, Thru, Right, U-Turn), every column present even when
zero, so bins of different days line up.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
from pathlib import Path

from .counts import Bin
from .layout import Layout
from .vehicles import CLASSES

TURN_COLUMNS = (("left", "Left"), ("through", "Thru"), ("right", "Right"), ("uturn", "U-Turn"))
EPOCH_FROM_S = 10 * 365 * 86400  # clock values above this are UTC seconds, below video seconds


def stamp(t: float) -> str:
    """A bin boundary as text: ISO 8601 UTC for the live clock, seconds for a video's clock."""
    if t >= EPOCH_FROM_S:
        return dt.datetime.fromtimestamp(t, dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    return f"{t:g}"


def parse_time(text: str) -> float:
    """``--from`` / ``--to``: seconds (a video's clock or UTC epoch) or an ISO 8601 time (UTC
    unless it says otherwise). ValueError for anything else."""
    try:
        return float(text)
    except ValueError:
        pass
    s = text.strip().replace("Z", "+00:00")
    d = dt.datetime.fromisoformat(s)
    if d.tzinfo is None:
        d = d.replace(tzinfo=dt.timezone.utc)
    return d.timestamp()


def select(bins: list[Bin], t_from: float | None, t_to: float | None) -> list[Bin]:
    """Bins that start at or after ``t_from`` and end at or before ``t_to``."""
    return [b for b in bins if (t_from is None or b.start_s >= t_from - 1e-6)
            and (t_to is None or b.end_s <= t_to + 1e-6)]


def to_json(bins: list[Bin], layout: Layout, **meta) -> dict:
    return {**meta, "bin_s": (bins[0].end_s - bins[0].start_s) if bins else None,
            "movement_turns": {m: layout.movement(*m.split("->")) for m in layout.movements()},
            "bins": [b.to_dict() for b in bins]}


def columns(layout: Layout) -> list[tuple[str, str, str, str]]:
    """(header, approach, turn, class) of every CSV column after the interval start."""
    out = []
    for a in layout.approaches:
        for turn, label in TURN_COLUMNS:
            for cls in CLASSES:
                out.append((f"{a.name} {label} {cls}", a.name, turn, cls))
    return out


def to_csv(bins: list[Bin], layout: Layout) -> str:
    cols = columns(layout)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["Interval Start"] + [c[0] for c in cols])
    for b in bins:
        cell: dict[tuple[str, str, str], int] = {}
        for mv, by_cls in b.movements.items():
            frm, to = mv.split("->")
            if frm not in layout.by_name or to not in layout.by_name:
                continue  # an approach no longer configured
            turn = layout.movement(frm, to)
            for cls, n in by_cls.items():
                cell[(frm, turn, cls)] = cell.get((frm, turn, cls), 0) + n
        w.writerow([stamp(b.start_s)] + [cell.get((a, t, c), 0) for _, a, t, c in cols])
    return buf.getvalue()


def totals(bins: list[Bin]) -> dict[str, dict[str, int]]:
    """Movement -> class -> vehicles over all ``bins``."""
    out: dict[str, dict[str, int]] = {}
    for b in bins:
        for mv, by_cls in b.movements.items():
            m = out.setdefault(mv, {})
            for cls, n in by_cls.items():
                m[cls] = m.get(cls, 0) + n
    return out


def plot(bins: list[Bin], layout: Layout, path: str | Path, title: str = "",
         reference: list[Bin] | None = None, reference_label: str = "true total") -> None:
    """Stacked bars: vehicles per bin by approach and turn (needs matplotlib); ``reference``
    (the truth, same bins) as a black mark per bin."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 4.5), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    keys = [(a.name, t) for a in layout.approaches for t, _ in TURN_COLUMNS]
    x = list(range(len(bins)))
    bottom = [0] * len(bins)
    shade = {"left": 1.0, "through": 0.7, "right": 0.45, "uturn": 0.25}
    import matplotlib

    palette = matplotlib.colormaps["tab10"]
    for i, (ap, turn) in enumerate(keys):
        h = []
        for b in bins:
            n = 0
            for mv, by_cls in b.movements.items():
                frm, to = mv.split("->")
                if frm == ap and to in layout.by_name and layout.movement(frm, to) == turn:
                    n += sum(by_cls.values())
            h.append(n)
        if not any(h):
            continue
        ai = [a.name for a in layout.approaches].index(ap)
        ax.bar(x, h, bottom=bottom, color=palette(ai % 10), alpha=shade[turn],
               hatch="//" if turn == "uturn" else None,
               label=f"{ap} {dict(TURN_COLUMNS)[turn]}", edgecolor="white", linewidth=0.5)
        bottom = [a + b for a, b in zip(bottom, h)]
    ref: dict = {}
    if reference is not None:
        ref = {round(b.start_s, 3): b.total() for b in reference}
        ax.plot(x, [ref.get(round(b.start_s, 3), 0) for b in bins], "k_", markersize=18,
                markeredgewidth=2.5, label=reference_label)
    top = max(bottom + ([max(ref.values())] if reference is not None and ref else []), default=1)
    ax.set_ylim(0, max(1, top) * 1.45)  # room for the legend above the bars
    ax.set_xticks(x)
    ax.set_xticklabels([stamp(b.start_s) for b in bins], rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("vehicles")
    ax.set_xlabel("bin start")
    ax.set_title(title or "turning-movement counts by bin")
    ax.legend(fontsize=7, ncol=4, loc="upper left", frameon=False)
    fig.tight_layout()
    fig.savefig(str(path))
