"""The README's analytics table: `rspu eval --analytics` JSON files -> one markdown row each.

    python tools/analytics_table.py NAME=EVAL.json ...

(each EVAL.json from `rspu eval --gt SCENE --tracks T --analytics --bin-s 60 --json EVAL.json`;
the last column is its count breakdown, rspu.eval.count_breakdown)."""

from __future__ import annotations

import json
import sys


def row(name: str, path: str) -> str:
    a = json.load(open(path))["analytics"]
    p, q, c = a["presence"], a["queues"], a["counts"]
    mv = [m for m in c["per_movement"].values() if m["true"] >= 3]
    worst = min((m["accuracy"] for m in mv), default=None)
    acc = c["overall_accuracy"]
    cells = [name,
             f"{p['agreement']:.2%}", f"{p['missed_calls']}/{p['false_calls']} of {p['true_calls']}",
             f"{p['on_delay_s']['p90']} / {p['off_delay_s']['p90']}",
             f"{q['vehicles']['p90']} ({q['metres']['p90']} m), n={q['samples']}",
             f"{'-' if acc is None else format(acc, '.1%')} ({c['counted_vehicles']}/{c['true_vehicles']})",
             f"{'-' if worst is None else format(worst, '.0%')} ({len(mv)} mvts >= 3 veh)"]
    b = c.get("breakdown")
    if b:
        cells.append(f"{b['right']} / {b['wrong']} / {b['fragmented']} / "
                     f"{b['one_track_no_entry'] + b['one_track_no_exit']} / {b['never_tracked']}"
                     f"; +{sum(b['extra'].values())}")
    return "| " + " | ".join(cells) + " |"


if __name__ == "__main__":
    print("| scene, tracks | presence agreement | missed/false calls | on/off delay p90 (s) | "
          "queue error p90 vehicles (m) | counts overall (counted/true) | worst movement | "
          "true movements: right / wrong / fragmented / one track, an end missing / never "
          "tracked; + extra counts |")
    print("|---|---|---|---|---|---|---|---|")
    for arg in sys.argv[1:]:
        name, _, path = arg.partition("=")
        print(row(name, path))
