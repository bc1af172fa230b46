"""The loop's stage times second by second in a recorded session: how much of a stage's spread
is the machine.  On a virtual machine the host's speed changes from one second to the next;
when read (bus I/O), compute and write move together, the code did not change, the CPU did.

    forcelfd teleop --realtime --rt-priority 50 --cpu 1 --demos 4 --seed 0 --out /tmp/rt.mcap
    python experiments/stage_windows.py /tmp/rt.mcap          # 1 s windows, the first 0.5 s left out
    python experiments/stage_windows.py /tmp/rt.mcap --json

Prints per window the median (and p99 of compute and of the force path) in microseconds, and
the correlation across windows of the read and write medians with the compute median.
"""

import argparse
import json

import numpy as np

from forcelfd.session import SessionReader
from forcelfd.cli import script_errors

if __name__ == "__main__":
    with script_errors("stage_windows"):
        ap = argparse.ArgumentParser()
        ap.add_argument("session")
        ap.add_argument("--window", type=int, default=1000, help="cycles per window (default 1000: 1 s)")
        ap.add_argument("--skip", type=int, default=500, help="first cycles left out (cold start)")
        ap.add_argument("--json", action="store_true")
        a = ap.parse_args()
        rec = SessionReader(a.session).records[a.skip:]
        cols = {k: rec[f"t_{k}_ns"] / 1e3 for k in ("read", "compute", "write")}
        if "t_force_ns" in rec.dtype.names:
            cols["force"] = rec["t_force_ns"] / 1e3
        rows = []
        for k in range(0, len(rec) - a.window + 1, a.window):
            s = slice(k, k + a.window)
            row = {"first_cycle": int(rec["cycle"][k])}
            row.update({f"{n}_p50": round(float(np.median(v[s])), 1) for n, v in cols.items()})
            row.update({f"{n}_p99": round(float(np.percentile(v[s], 99)), 1) for n, v in cols.items() if n in ("compute", "force")})
            rows.append(row)
        c = np.array([r["compute_p50"] for r in rows])
        out = {"windows": rows, "compute_p50_range_us": [round(float(c.min()), 1), round(float(c.max()), 1)],
               "corr_read_compute": round(float(np.corrcoef([r["read_p50"] for r in rows], c)[0, 1]), 3),
               "corr_write_compute": round(float(np.corrcoef([r["write_p50"] for r in rows], c)[0, 1]), 3),
               "compute_p99_overall_us": round(float(np.percentile(cols["compute"], 99)), 1)}
        quarter = np.percentile(c, 25)
        fastest = [r for r in rows if r["compute_p50"] <= quarter]
        out["fastest_quarter_compute_p99_us"] = round(float(np.median([r["compute_p99"] for r in fastest])), 1)
        if a.json:
            print(json.dumps(out))
        else:
            names = [k for k in rows[0] if k != "first_cycle"]
            print("cycle  " + " ".join(f"{n:>12s}" for n in names))
            for r in rows:
                print(f"{r['first_cycle']:6d} " + " ".join(f"{r[n]:12.1f}" for n in names))
            print(f"compute p50 over windows {out['compute_p50_range_us'][0]}-{out['compute_p50_range_us'][1]} us; "
                  f"correlation with compute p50: read {out['corr_read_compute']}, write {out['corr_write_compute']}; "
                  f"compute p99 overall {out['compute_p99_overall_us']} us, median window p99 in the fastest quarter "
                  f"{out['fastest_quarter_compute_p99_us']} us")
