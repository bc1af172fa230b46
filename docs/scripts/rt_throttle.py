"""The kernel's real-time bandwidth limit, seen from Python: a SCHED_FIFO thread pinned to
the last CPU runs for ``--seconds``, either without ever sleeping (``spin``) or sleeping
``--sleep-us`` out of every millisecond (``sleep``), and prints every gap of more than 5 ms
between two of its clock reads (the times the kernel did not run it).  Needs root (or
CAP_SYS_NICE) for SCHED_FIFO.

    python docs/scripts/rt_throttle.py                 # both modes, 4 s each
    python docs/scripts/rt_throttle.py --json

With Linux's default limit (``kernel.sched_rt_runtime_us`` 950000 of 1000000) the spinning
thread is stopped for about 50 ms every second; ``sysctl -w kernel.sched_rt_runtime_us=-1``
lifts it.
"""

import argparse
import json
import os
import time

from forcelfd.clock import rt_limit

args = argparse.ArgumentParser()
args.add_argument("--seconds", type=float, default=4.0)
args.add_argument("--sleep-us", type=float, default=100.0)
args.add_argument("--seed", type=int, default=0, help="unused: nothing here is random")
args.add_argument("--json", action="store_true")
args = args.parse_args()


def run(mode: str) -> list:
    n = int(args.seconds * 1e9)
    t0 = last = time.monotonic_ns()
    next_sleep = t0 + 1_000_000
    gaps = []
    while last - t0 < n:
        now = time.monotonic_ns()
        if now - last > 5_000_000:
            gaps.append([round((now - t0) / 1e9, 2), round((now - last) / 1e6, 1)])
        last = now
        if mode == "sleep" and now >= next_sleep:
            time.sleep(args.sleep_us * 1e-6)
            next_sleep += 1_000_000
            last = time.monotonic_ns()
    return gaps


cpu = (os.cpu_count() or 1) - 1
saved = (os.sched_getaffinity(0), os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
try:
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
except PermissionError:
    raise SystemExit("SCHED_FIFO was refused: run as root or give python CAP_SYS_NICE")
try:
    out = {"kernel_rt_limit_us": rt_limit(), "cpu": cpu,
           "gaps_over_5ms_spin [s, ms]": run("spin"), f"gaps_over_5ms_sleep_{args.sleep_us:g}us_per_ms [s, ms]": run("sleep")}
finally:
    os.sched_setscheduler(0, saved[1], os.sched_param(saved[2]))
    os.sched_setaffinity(0, saved[0])
print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
