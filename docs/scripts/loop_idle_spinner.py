"""Does keeping the loop's virtual CPU awake change the stage times?  Alternating runs of the
bench's main wiring (``ProcessTeachSession`` on the wall clock, SCHED_FIFO 50 pinned to CPU 1,
the devices in their own process) without and with a SCHED_IDLE busy loop pinned to the same
CPU (it runs only while the loop sleeps, so the virtual CPU never halts).

    python docs/scripts/loop_idle_spinner.py               # 3 rounds of 10 s each way
    python docs/scripts/loop_idle_spinner.py --seconds 20 --rounds 2
"""

import argparse
import os
import subprocess
import sys
import time

from forcelfd.bench.loop import _wall_run

if __name__ == "__main__":  # the device process is spawned: no re-run on its import
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cpu", type=int, default=(os.cpu_count() or 1) - 1, help="the loop's CPU (the bench's: the last)")
    a = ap.parse_args()
    spinner_cmd = ["chrt", "-i", "0", "taskset", "-c", str(a.cpu), sys.executable, "-c", "while True: pass"]
    for _ in range(a.rounds):
        for spin in (False, True):
            p = subprocess.Popen(spinner_cmd) if spin else None
            time.sleep(0.3)
            try:
                r = _wall_run(a.seconds, 0, process=True, fifo=True)
            finally:
                if p is not None:
                    p.kill()
                    p.wait()
            print(f"{'idle spinner' if spin else 'plain       '} load {os.getloadavg()[0]:.2f}  "
                  f"compute p50/p99 {r['compute_us']['p50']:.0f}/{r['compute_us']['p99']:.0f}  "
                  f"force path {r['force_path_us']['p50']:.0f}/{r['force_path_us']['p99']:.0f}  "
                  f"read p50 {r['read_bus_io_us']['p50']:.0f}  write p50 {r['write_bus_io_us']['p50']:.0f}  "
                  f"missed {r['missed_pct']} %", flush=True)
