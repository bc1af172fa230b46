"""Where the loop's compute stage spends its time: ``Loop._force`` (the haptic channel) and ``Loop._arm_command`` (the teleop step) and their parts, timed per
call (``time.perf_counter_ns``) in a simulated-clock ball-in-box session, SCHED_FIFO pinned
when the OS allows (as ``forcelfd bench loop``'s ``sim_clock_fifo_pinned``), or with
``--wall`` in the bench's main wiring (``ProcessTeachSession`` on the wall clock, SCHED_FIFO 50
pinned to CPU 1, the devices in their own process). The timers cost too: with all of them
the stage's p50 was 285 us where the bench (one timer) measured 180, so read the parts as
shares, and a part's figure includes the timers of what it contains.

    python docs/scripts/profile_compute.py                 # 5000 cycles, the first 500 left out
    python docs/scripts/profile_compute.py --cycles 20000
    python docs/scripts/profile_compute.py --wall --cycles 30000
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin

import forcelfd.teleop as teleop_module
from forcelfd.bench.loop import _fifo_off, _fifo_on, _timed
from forcelfd.sim import TeachConfig, TeachSession

PARTS = (("teleop", "step", "teleop step"), ("teleop", "_target", "  target pose"),
         ("teleop", "_ik_step", "  IK step"), ("teleop", "_integrate", "    integrate"),
         ("teleop", "_compiled_step", "  compiled step (target, IK, integrate)"),
         ("compensator", "payload_reading", "payload"), ("accel", "update", "acceleration"),
         ("fir", "step", "FIR (12 channels)"), ("supervisor", "check_inputs", "supervisor inputs"),
         ("supervisor", "check_command", "supervisor command"), ("supervisor", "update", "supervisor update"),
         ("renderer", "render", "rendering"), (None, "R_world_sensor", "R_world_sensor"))

if __name__ == "__main__":  # with --wall the device process is spawned: no re-run on its import
    args = argparse.ArgumentParser()
    args.add_argument("--cycles", type=int, default=5000)
    args.add_argument("--seed", type=int, default=0)
    args.add_argument("--wall", action="store_true", help="the wall clock, devices in their own process")
    args = args.parse_args()
    times: dict[str, list] = {}

    def wrap(obj, name, label=None):
        setattr(obj, name, _timed(getattr(obj, name), times.setdefault(label or name, [])))

    for name in ("computeFrameJacobian", "log3", "exp3"):  # every caller's, the teleop step's among them
        wrap(pin, name, f"pin.{name} (all callers)")
    for name in ("_dot", "_solve_spd", "_handle_pose", "_finite_vector"):
        wrap(teleop_module, name, f"teleop.{name}")
    with tempfile.TemporaryDirectory() as tmp:
        if args.wall:
            from forcelfd.sim_process import ProcessTeachSession

            s = ProcessTeachSession(TeachConfig(realtime=True, seed=args.seed, rt_priority=50, cpu=1),
                                    out=Path(tmp) / "s.mcap", true_payload=True)
        else:
            s = TeachSession(TeachConfig(seed=args.seed), out=Path(tmp) / "s.mcap")
        with s:
            p = s.loop.p
            wrap(s.loop, "_force", "compute: the force path")
            wrap(s.loop, "_arm_command", "compute: the arm (teleop step)")
            for attr, name, label in PARTS:
                wrap(p if attr is None else getattr(p, attr), name, label)
            saved = None if args.wall else _fifo_on(1)  # the wall clock sets its own
            try:
                s.record(10_000, max_cycles=args.cycles)
            finally:
                _fifo_off(saved)
    print(f"{'part':32s} {'calls':>7s} {'p50 us':>8s} {'p99 us':>8s} {'p99/p50':>8s}")
    for label, v in times.items():
        a = np.array(v[len(v) // 10:]) / 1e3
        if len(a):
            p50, p99 = np.percentile(a, 50), np.percentile(a, 99)
            print(f"{label:32s} {len(a):7d} {p50:8.1f} {p99:8.1f} {p99 / p50:8.2f}")
