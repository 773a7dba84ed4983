"""The overall table of several ``rspu detect --labels FILE.json --json OUT`` results (one per
camera): counts added, recall and precision recomputed.

    python tools/fisheye_table.py runs/nw-learned.json runs/se-learned.json runs/sw-learned.json
"""

from __future__ import annotations

import json
import sys

from rspu.eval.footprint_score import combine, format_score


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    res = [json.loads(open(p).read()) for p in argv]
    methods = sorted({r.get("method", "?") for r in res})
    print(format_score(combine(res), f"overall of {len(res)} results ({'; '.join(methods)})"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
