"""What closing one chunk of the session file costs, with and without MCAP message indexes:
``SessionWriter(thread=False, compression="lz4")`` as the wall-clock slack writer uses it, 100
records a chunk (0.1 s at 1 kHz), each chunk's close timed under cProfile (as in
docs/teleop.md) and without it, both layouts in turns.

    python docs/scripts/chunk_close_cost.py             # 100 chunks each
    python docs/scripts/chunk_close_cost.py --json
"""

import argparse
import cProfile
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from forcelfd.session import SessionWriter, new_record

args = argparse.ArgumentParser()
args.add_argument("--chunks", type=int, default=100)
args.add_argument("--records", type=int, default=100, help="records per chunk")
args.add_argument("--seed", type=int, default=0)
args.add_argument("--json", action="store_true")
args = args.parse_args()
rng = np.random.default_rng(args.seed)
rec = new_record()
out = {}
with tempfile.TemporaryDirectory() as tmp:
    writers = {index: SessionWriter(Path(tmp) / f"{index}.mcap", {}, thread=False, chunk_period_ns=10**9,
                                    compression="lz4", message_index=index) for index in (True, False)}
    costs = {(index, prof): [] for index in writers for prof in (False, True)}
    for k in range(args.chunks):
        for prof in (False, True):
            for index, w in writers.items():
                for i in range(args.records):
                    rec["q"][...] = rng.normal(size=6)
                    rec["t_ns"][...] = (2 * k + prof) * args.records + i
                    w.put(rec)
                w._drain(10**6)
                p = cProfile.Profile() if prof else None
                if p:
                    p.enable()
                t0 = time.perf_counter_ns()
                w._flush()
                costs[index, prof].append(time.perf_counter_ns() - t0)
                if p:
                    p.disable()
    for w in writers.values():
        w.close()
for (index, prof), c in costs.items():
    key = ("with" if index else "without") + "_message_index" + ("_cprofile" if prof else "")
    out[key] = {"p50_us": round(float(np.median(c)) / 1e3, 1), "p90_us": round(float(np.percentile(c, 90)) / 1e3, 1)}
out["ratio_p50_with_over_without"] = round(out["with_message_index"]["p50_us"] / out["without_message_index"]["p50_us"], 2)
out["ratio_p50_with_over_without_cprofile"] = round(out["with_message_index_cprofile"]["p50_us"]
                                                    / out["without_message_index_cprofile"]["p50_us"], 2)
if args.json:
    print(json.dumps(out))
else:
    for k, v in out.items():
        print(f"{k:40s} {v}")
