"""Mean of `rspu bench --json` results: python tools/bench_mean.py A.json B.json ... [--method cascade]"""
import json
import sys

args = [a for a in sys.argv[1:] if not a.startswith("--")]
meth = "cascade"
keys = [("mota",), ("idf1",), ("error_m", "mean"), ("error_m", "p95"), ("stopped", "recall"),
        ("moving", "recall")]
rows = []
for p in args:
    d = json.load(open(p))["methods"][meth]
    t = d.get("tracking", {})
    vals = []
    for k in keys:
        v = t
        for kk in k:
            v = v.get(kk, float("nan")) if isinstance(v, dict) else float("nan")
        vals.append(float(v))
    vals.append(float(d.get("pixels", {}).get("f_measure", float("nan"))))
    sm = d["stages_ms"]
    vals.append(float(sm.get("interpret", [0, 0])[0]))
    rows.append(vals)
    print(f"{p:<40} " + " ".join(f"{v:6.3f}" for v in vals))
n = len(rows)
print(f"{'mean':<40} " + " ".join(f"{sum(r[i] for r in rows) / n:6.3f}" for i in range(len(rows[0]))))
print("cols: MOTA IDF1 err p95 stopR movR pixF interpret_ms_median")
