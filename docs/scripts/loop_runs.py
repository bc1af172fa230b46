"""Repeated runs of ``forcelfd bench loop``'s main wiring (``ProcessTeachSession``, SCHED_FIFO
pinned, the world in its own process), alternating the links between the processes, one line
each: missed deadlines, stalls (10 ms or more) and the host's stolen time on each CPU, stage
times.  For what one bench run cannot show on a machine whose speed changes minute to minute.

    python docs/scripts/loop_runs.py                                  # 3 x (forcelfd_udp, udp_multicast), 10 s each
    python docs/scripts/loop_runs.py --rounds 3 --seconds 60 --links forcelfd_udp
"""

import argparse
import json

from forcelfd.bench.loop import _wall_run
from forcelfd.sim_process import LINKS

if __name__ == "__main__":  # the device process is spawned: the module must not re-run on import
    args = argparse.ArgumentParser()
    args.add_argument("--rounds", type=int, default=3)
    args.add_argument("--seconds", type=float, default=10.0)
    args.add_argument("--links", default=",".join(LINKS), help="comma-separated, taken in turn each round")
    args.add_argument("--seed", type=int, default=0)
    args = args.parse_args()
    for r in range(args.rounds):
        for link in args.links.split(","):
            m = _wall_run(args.seconds, args.seed, fifo=True, process=True, link=link)
            print(json.dumps({"round": r, "link": link, "missed_pct": m["missed_pct"], "missed": m["missed_deadlines"],
                              "stalls": m["stalls"], "host_steal_ms": m["host_steal_ms"],
                              **{k: m[k]["p50"] for k in ("read_bus_io_us", "write_bus_io_us", "compute_us")},
                              "compute_p99_us": m["compute_us"]["p99"], "cycle_work_us": m["cycle_work_us"],
                              "stale_samples": m["stale_samples"]}), flush=True)
