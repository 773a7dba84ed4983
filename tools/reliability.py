#!/usr/bin/env python3
"""Regenerate the reliability table of docs/results.md from real runs.

    python tools/reliability.py            # fault + multi-host tests (~3 min), table to stdout
    python tools/reliability.py --soak     # + the 36,000-frame soak (~15 min at 320x320)
    python tools/reliability.py --write    # also replace the table in docs/results.md (and
                                           # docs/reliability.json; figures not re-measured stay)
    python tools/reliability.py --from-json docs/reliability.json   # render stored figures

Runs the tests that measure (tests/test_faults.py, tests/test_multihost.py, tests/test_soak.py)
with RSPU_RELIABILITY_JSON set, then renders what they stored. Figures measured on a loaded
machine are upper bounds; run it on the target box for the real ones.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- reliability:begin -->", "<!-- reliability:end -->"
STORE = ROOT / "docs" / "reliability.json"  # the figures behind the table
RESULTS = ROOT / "docs" / "results.md"  # where the table is


def run(soak: bool, out: Path) -> int:
    tests = ["tests/test_faults.py", "tests/test_multihost.py", "tests/test_systemd.py",
             "tests/test_security.py", "tests/test_bad_input.py"]
    if soak:
        tests.append("tests/test_soak.py")
    env = dict(os.environ, RSPU_RELIABILITY_JSON=str(out))
    if soak:
        env["RSPU_RUN_SOAK"] = "1"
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests]
    return subprocess.call(cmd, cwd=ROOT, env=env)


def _v(x, unit="", fmt="{:.2f}"):
    return "-" if x is None else fmt.format(x) + unit


def table(d: dict) -> str:
    f = d.get("faults", {})
    mh = d.get("multihost", {})
    rows = [
        ("Worker SIGKILL -> replacement publishing", _v(f.get("worker_sigkill_to_publishing_s"), " s"), "<= 2 s"),
        ("Worker hang (SIGSTOP) -> visible in health", _v(f.get("worker_hang_visible_in_health_s"), " s"), "<= 1 s"),
        ("Hang declared -> replacement publishing", _v(f.get("worker_hang_declared_to_publishing_s"), " s"), "<= 2 s"),
        ("Daemon SIGKILL -> restarted unit publishing", _v(f.get("daemon_sigkill_restart_to_publishing_s"), " s"), "nothing left in /dev/shm"),
    ]
    for k, label in (("camera_back_at_configured_size_to_publishing_s", "Camera back at the configured size -> publishing (s)"),
                     ("corrupt_file_batches_published", "Corrupt H.264 file, looped: batches published (daemon up)"),
                     ("wall_clock_jump_publishing_gap_s", "Wall-clock jump +1 h / -2 h: largest gap between batches (s)")):
        if k in f:
            rows.append((label, _v(f[k], "", "{:g}"), ""))
    if mh:
        b, i = mh.get("baseline", {}), mh.get("impaired_50ms_5pct", {})
        for site in ("site-a", "site-b"):
            bv, iv = b.get("vehicle", {}).get(site, {}), i.get("vehicle", {}).get(site, {})
            rows.append((f"Vehicle <- {site} via router, clean link",
                         f"{_v(bv.get('rate_hz'), ' Hz', '{:.1f}')}, p50 {_v(bv.get('latency_p50_ms'), ' ms', '{:.0f}')}, "
                         f"p95 {_v(bv.get('latency_p95_ms'), ' ms', '{:.0f}')}", ""))
            rows.append((f"Vehicle <- {site}, link 50 ms + 5 % loss",
                         f"{_v(iv.get('rate_hz'), ' Hz', '{:.1f}')}, p50 {_v(iv.get('latency_p50_ms'), ' ms', '{:.0f}')}, "
                         f"p95 {_v(iv.get('latency_p95_ms'), ' ms', '{:.0f}')}", "units unaffected"))
        iu = i.get("units", {})
        if iu:
            rows.append(("Units during the impaired link", ", ".join(
                f"{k} {v['fps']:.1f} FPS" for k, v in sorted(iu.items())), "= clean-link rate"))
        p = mh.get("partition_10s", {}).get("resume_s", {})
        if p:
            rows.append(("10 s vehicle-link partition -> delivery resumes",
                         _v(max(p.values()), " s"), "<= 2 s after the link returns"))
        r = mh.get("router_restart", {}).get("resume_s", {})
        if r:
            rows.append((f"Router down {mh['router_restart'].get('down_s', '?'):g} s -> delivery resumes",
                         _v(max(r.values()), " s"), "<= 2 s after the router returns"))
        if mh.get("impairment"):
            rows.append(("Link impairment method", mh["impairment"], ""))
    b = d.get("badinput")
    if b:
        br = b.get("by_rule", {})
        tried = sum(v["tried"] for v in br.values())
        ok = sum(v["answered"] for v in br.values())
        per = ", ".join(f"{BAD_INPUT_RULES.get(r, r)} {v['answered']}/{v['tried']}"
                        for r, v in sorted(br.items()))
        rows.append((f"Bad input: {tried} cases of {len(br)} classes (tests/test_bad_input.py; "
                     "how each class answers: docs/bad-input.md)",
                     f"{ok}/{tried} answered as listed: {per}",
                     "exit 2 naming the key/option, value and reason, before any work; nothing "
                     "overwritten; never a traceback or a password"))
        sig = b.get("signals", [])
        if sig:
            first = [s["sent_at_s"] for s in sig if s["at"] == "handlers"]
            clean = sum(s["rc"] == 0 for s in sig)
            rows.append((f"SIGTERM/SIGINT/SIGHUP to rspu run or its process group, {len(sig)} "
                         "moments (from the first the process can catch, to a running unit)",
                         f"exit 0 in {clean}/{len(sig)}; caught from "
                         f"{min(first, default=0):.2f} s after exec on",
                         "exit 0, state saved, no leaked shared memory, no worker crash logged"))
    s = d.get("soak")
    if s:
        rows.append((f"Soak: {s['frames']} frames at {s['size']}x{s['size']}, full speed",
                     f"{s['fps']} FPS, {s['duration_s'] / 60:.1f} min", ""))
        for who in ("daemon", "worker"):
            rows.append((f"Soak: {who} RSS after warm-up -> end",
                         f"{s[f'{who}_rss_mb_after_warmup']} -> {s[f'{who}_rss_mb_end']} MB "
                         f"({s[f'{who}_rss_growth_pct']:+.1f} %)", "<= +5 %"))
            rows.append((f"Soak: {who} fds / threads (min-max)",
                         f"{s[f'{who}_fds'][0]:.0f}-{s[f'{who}_fds'][1]:.0f} / "
                         f"{s[f'{who}_threads'][0]:.0f}-{s[f'{who}_threads'][1]:.0f}", "constant"))
    out = ["| What | Measured | Requirement |", "|---|---|---|"]
    out += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(out)


BAD_INPUT_RULES = {"1": "input kept", "2": "config runs", "3": "absurd camera",
                   "4": "signals", "5": "scores", "6": "outputs checked first",
                   "7": "camera faults named", "8": "newcomer", "9": "numbers checked"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--soak", action="store_true", help="include the 36,000-frame soak")
    ap.add_argument("--write", action="store_true", help="replace the table in docs/results.md")
    ap.add_argument("--from-json", help="render a stored result file instead of running")
    a = ap.parse_args()
    if a.from_json:
        d = json.loads(Path(a.from_json).read_text())
        rc = 0
    else:
        out = Path(tempfile.mkdtemp(prefix="rspu-rel-")) / "reliability.json"
        rc = run(a.soak, out)
        new = json.loads(out.read_text()) if out.exists() else {}
        # keep the figures not measured this time (the soak, without --soak)
        d = json.loads(STORE.read_text()) if STORE.exists() else {}
        d.update(new)
        if a.write:
            STORE.write_text(json.dumps(d, indent=1) + "\n")
        print(f"figures: {out}", file=sys.stderr)
    t = table(d)
    print(t)
    if a.write:
        text = RESULTS.read_text()
        if BEGIN in text and END in text:
            pre, rest = text.split(BEGIN, 1)
            _, post = rest.split(END, 1)
            RESULTS.write_text(f"{pre}{BEGIN}\n{t}\n{END}{post}")
        else:
            print(f"{RESULTS} has no reliability markers; not written", file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main())
