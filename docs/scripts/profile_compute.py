"""Where the loop's compute stage spends its time: ``Loop._compute`` and its parts, timed per
call (``time.perf_counter_ns``) in a simulated-clock ball-in-box session, SCHED_FIFO pinned
when the OS allows (as ``forcelfd bench loop``'s ``sim_clock_fifo_pinned``). The timers cost
too: with all of them the stage's p50 was 285 us where the bench (one timer) measured 180, so
read the parts as shares, and a part's figure includes the timers of what it contains.

    python docs/scripts/profile_compute.py                 # 5000 cycles, the first 500 left out
    python docs/scripts/profile_compute.py --cycles 20000
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin

import forcelfd.teleop as teleop_module
from forcelfd.bench.loop import _fifo_off, _fifo_on, _timed
from forcelfd.sim import TeachConfig, TeachSession

args = argparse.ArgumentParser()
args.add_argument("--cycles", type=int, default=5000)
args.add_argument("--seed", type=int, default=0)
args = args.parse_args()
times: dict[str, list] = {}


def wrap(obj, name, label=None):
    setattr(obj, name, _timed(getattr(obj, name), times.setdefault(label or name, [])))


for name in ("computeFrameJacobian", "log3", "exp3"):  # every caller's, the teleop step's among them
    wrap(pin, name, f"pin.{name} (all callers)")
for name in ("_dot", "_solve_spd", "_handle_pose", "_finite_vector"):
    wrap(teleop_module, name, f"teleop.{name}")
with tempfile.TemporaryDirectory() as tmp:
    with TeachSession(TeachConfig(seed=args.seed), out=Path(tmp) / "s.mcap") as s:
        p = s.loop.p
        wrap(s.loop, "_compute", "compute stage")
        for obj, name, label in ((p.teleop, "step", "teleop step"), (p.teleop, "_target", "  target pose"),
                                 (p.teleop, "_ik_step", "  IK step"), (p.teleop, "_integrate", "    integrate"),
                                 (p.compensator, "payload_reading", "payload"), (p.accel, "update", "acceleration"),
                                 (p.fir, "step", "FIR (12 channels)"), (p.supervisor, "check_inputs", "supervisor inputs"),
                                 (p.supervisor, "check_command", "supervisor command"),
                                 (p.supervisor, "update", "supervisor update"), (p.renderer, "render", "rendering"),
                                 (p, "R_world_sensor", "R_world_sensor")):
            wrap(obj, name, label)
        saved = _fifo_on(1)
        try:
            s.record(10_000, max_cycles=args.cycles)
        finally:
            _fifo_off(saved)
print(f"{'part':32s} {'calls':>7s} {'p50 us':>8s} {'p99 us':>8s}")
for label, v in times.items():
    a = np.array(v[len(v) // 10:]) / 1e3
    if len(a):
        print(f"{label:32s} {len(a):7d} {np.percentile(a, 50):8.1f} {np.percentile(a, 99):8.1f}")
