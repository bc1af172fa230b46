"""Bench section ``loop``: the 1 kHz wall-clock loop with the simulated devices.

Runs ``forcelfd.sim.TeachSession`` on the wall clock (simulated CAN nodes on the python-can
virtual bus, MuJoCo ball-in-box, scripted teacher, session writer thread) for 60 s
(``quick``: 5 s) and reports lateness of each cycle start after its deadline, missed
deadlines, and the per-stage times (read and write = bus I/O, compute).  The main run
services the nodes in the loop thread; a second run has them answer from their own threads
(as hardware does; every exchange is then a GIL hand-off).  The alternative measured in
the same run: pacing with a plain ``time.sleep`` to each deadline (no spin).  Also the
simulated clock's speed as a multiple of real time, and the machine's load average (the
machine is shared: read the figures with it).

Targets (issue 5, this 2-core machine): compute p99 <= 200 us, lateness p99 <= 50 us,
missed deadlines <= 0.1 %.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from . import percentiles_us
from ..clock import WallClock

TARGETS = {"compute_p99_us": 200.0, "lateness_p99_us": 50.0, "missed_pct": 0.1}


class _SleepOnlyClock(WallClock):
    """The alternative: ``time.sleep`` to the deadline, no spin (spin_ns = 0)."""

    def __init__(self):
        super().__init__(spin_ns=0)


def _wall_run(seconds: float, seed: int, threaded: bool, clock=None, fifo: bool = False) -> dict:
    from ..sim import TeachConfig, TeachSession

    n = int(seconds * 1000)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.mcap"
        rt = {"rt_priority": 50, "cpu": (os.cpu_count() or 1) - 1} if fifo else {}
        session = TeachSession(TeachConfig(realtime=True, seed=seed, threaded_nodes=threaded, **rt), out=out)
        if clock is not None:
            session.loop.clock = clock
            clock.add_stepper(session._advance)
        session.loop.stats.timing = np.zeros((n, 4), np.int64)
        try:
            res = session.record(10_000, max_cycles=n)
        finally:
            summary = session.close()
        timing = session.loop.stats.timing[: session.loop.stats.cycles]
        size = out.stat().st_size if out.exists() else 0
    cycles = len(timing)
    periods = cycles + res["skipped"]
    lat, read, comp, write = (timing[:, i] for i in range(4))
    return {
        "nodes": "threaded" if threaded else "serviced in the loop thread",
        "sched": "SCHED_FIFO 50, pinned to the last CPU" if fifo else "normal priority, any CPU",
        "seconds": seconds,
        "cycles": cycles,
        "lateness_us": percentiles_us(lat, (50, 99, 99.9)),
        "missed_deadlines": res["skipped"],
        "missed_pct": round(100.0 * res["skipped"] / max(periods, 1), 4),
        "overruns": res["overruns"],
        "late_over_100us": int(np.count_nonzero(lat > 100_000)),
        "read_bus_io_us": percentiles_us(read, (50, 99)),
        "compute_us": percentiles_us(comp, (50, 99)),
        "write_bus_io_us": percentiles_us(write, (50, 99)),
        "cycle_work_us": percentiles_us(read + comp + write, (50, 99)),
        "writer_dropped": summary["dropped"],
        "session_bytes_per_cycle": round(size / max(cycles, 1), 1),
        "notes": res["notes"],
    }


def _sim_speed(seconds: float, seed: int) -> dict:
    from ..sim import TeachConfig, TeachSession

    n = int(seconds * 1000)
    with tempfile.TemporaryDirectory() as tmp:
        with TeachSession(TeachConfig(seed=seed), out=Path(tmp) / "sim.mcap") as session:
            t0 = time.perf_counter()
            session.record(10_000, max_cycles=n)
            wall = time.perf_counter() - t0
    return {"sim_seconds": seconds, "wall_s": round(wall, 3), "speed_x_realtime": round(seconds / wall, 3),
            "us_per_cycle": round(wall / n * 1e6, 1)}


def run(seed: int = 0, quick: bool = False) -> dict:
    main = _wall_run(5.0 if quick else 60.0, seed, threaded=False)
    threaded = _wall_run(3.0 if quick else 20.0, seed, threaded=True)
    fifo = _wall_run(2.0 if quick else 10.0, seed, threaded=False, fifo=True)
    alt = _wall_run(2.0 if quick else 10.0, seed, threaded=False, clock=_SleepOnlyClock())
    sim = _sim_speed(1.0 if quick else 5.0, seed)
    p99, p99_alt = main["lateness_us"]["p99"], alt["lateness_us"]["p99"]
    met = {
        "compute_p99_us": main["compute_us"]["p99"] <= TARGETS["compute_p99_us"],
        "lateness_p99_us": p99 <= TARGETS["lateness_p99_us"],
        "missed_pct": main["missed_pct"] <= TARGETS["missed_pct"],
    }
    return {
        "wall_clock_sleep_spin": main,
        "wall_clock_threaded_nodes": threaded,
        "wall_clock_fifo_pinned": fifo,
        "alternative_sleep_only": alt,
        "lateness_p99_ratio_sleep_only_over_spin": round(p99_alt / p99, 2) if p99 else None,
        "sim_clock": sim,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "targets": TARGETS,
        "targets_met": met,
    }
