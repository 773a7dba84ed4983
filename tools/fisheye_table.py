"""The overall table of several ``rspu detect --labels FILE.json --json OUT`` results (one per
camera): counts added, recall and precision recomputed; ``--plot PNG`` draws recall per band
(within 1 m, 3 m and inside the labelled footprint) for each group of results.

    python tools/fisheye_table.py runs/nw-learned.json runs/se-learned.json runs/sw-learned.json
    python tools/fisheye_table.py --plot bands.png learned=runs/*-learned.json contour=runs/*-contour.json
"""

from __future__ import annotations

import argparse
import json
import sys

from rspu.eval.footprint_score import combine, format_score


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="+", help="result JSON files; NAME=FILE starts a group")
    ap.add_argument("--plot", metavar="PNG")
    args = ap.parse_args(argv)
    groups: dict[str, list[dict]] = {}
    name = "all"
    for item in args.results:
        if "=" in item:
            name, item = item.split("=", 1)
        groups.setdefault(name, []).append(json.loads(open(item).read()))
    combined = {}
    for name, res in groups.items():
        methods = sorted({r.get("method", "?") for r in res})
        combined[name] = combine(res)
        print(format_score(combined[name], f"{name}: overall of {len(res)} results "
                                           f"({'; '.join(methods)})"))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        crits = ["1 m", "3 m", "in footprint"]
        fig, axes = plt.subplots(1, len(crits), figsize=(4.2 * len(crits), 3.6), sharey=True)
        for ax, crit in zip(axes, crits):
            for k, (name, res) in enumerate(combined.items()):
                bands = res["criteria"][crit]["bands"]
                xs = list(bands)
                ys = [bands[b]["recall"] or 0.0 for b in xs]
                w = 0.8 / len(combined)
                ax.bar([i + k * w for i in range(len(xs))], ys, w, label=name)
            ax.set_xticks([i + 0.4 - 0.4 / len(combined) for i in range(len(xs))],
                          [f"{b} m" for b in xs], fontsize=8)
            ax.set_title(f"recall, {crit}")
            ax.set_ylim(0, 1.1)
            n = [bands[b]["labels"] for b in xs]
            for i, nn in enumerate(n):
                ax.text(i, 1.03, f"n={nn}", fontsize=7, ha="left")
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"plot -> {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
