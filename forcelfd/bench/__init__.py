"""Benchmarks: ``forcelfd bench`` runs sections and prints their figures as one JSON object.

A section is a module ``forcelfd.bench.<name>`` with ``run(seed: int, quick: bool) -> dict``.
Every figure is measured in the same run as the obvious alternative it is compared against,
and the section reports the ratio, because these shared machines are noisy.
"""

from __future__ import annotations

import importlib
import importlib.util
import platform
import time

import numpy as np

# name -> (module, what it measures)
SECTIONS: dict[str, tuple[str, str]] = {
    "filter": ("forcelfd.bench.filter", "streaming CLS FIR per sample vs scipy.signal.lfilter per sample"),
    "payload": ("forcelfd.bench.payload", "per-cycle payload compensation (Pinocchio regressor)"),
    "can": ("forcelfd.bench.can", "F/T poll and haptic exchange on the virtual bus; struct codecs vs cantools"),
    "sim": ("forcelfd.bench.sim", "MuJoCo real-time factors of the two tasks"),
    "loop": ("forcelfd.bench.loop", "1 kHz wall-clock loop lateness and per-stage compute"),
    "learn": ("forcelfd.bench.learn", "training time and GMRa step cost vs the gmr package"),
    "replay": ("forcelfd.bench.replay", "policy in the loop per cycle vs the teleop mapping; replay vs teach trial speed"),
    "sogp": ("forcelfd.bench.sogp", "SOGP predict + update at capacity 200 vs refitting scikit-learn's GP"),
    "teach": ("forcelfd.bench.teach", "the arbitration's and the learners' cost in the loop's compute vs replay"),
}


def available() -> list[str]:
    return [n for n, (m, _) in SECTIONS.items() if importlib.util.find_spec(m) is not None]


def run(sections: list[str], seed: int = 0, quick: bool = False) -> dict:
    out = {"machine": machine_info(), "sections": {}}
    for name in sections:
        mod = importlib.import_module(SECTIONS[name][0])
        t0 = time.perf_counter()
        res = mod.run(seed=seed, quick=quick)
        res["bench_wall_s"] = round(time.perf_counter() - t0, 3)
        out["sections"][name] = res
    return out


def machine_info() -> dict:
    import os

    from ..provenance import LEARNING, WORLD, installed_versions

    return {
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "platform": platform.platform(terse=True),
        "versions": installed_versions(LEARNING + WORLD, python=False),
    }


def time_per_call_us(fn, n: int, repeat: int = 5) -> dict:
    """Time ``fn()`` called ``n`` times, ``repeat`` rounds; per-call microseconds.

    Reports the best round (least disturbed by other load) and the median round.
    """
    rounds = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        for _ in range(n):
            fn()
        rounds.append((time.perf_counter_ns() - t0) / n / 1e3)
    rounds.sort()
    return {"best_us": round(rounds[0], 3), "median_us": round(rounds[len(rounds) // 2], 3)}


def rt_settings(fifo: bool = True) -> dict:
    """The wall-clock runs' scheduling: SCHED_FIFO 50 pinned to the last CPU (``TeachConfig`` /
    ``InteractiveConfig`` fields), or nothing (normal priority, any CPU)."""
    import os

    return {"rt_priority": 50, "cpu": (os.cpu_count() or 1) - 1} if fifo else {}


def percentiles_us(samples_ns, qs=(50, 99, 99.9)) -> dict:
    a = np.asarray(samples_ns, dtype=float) / 1e3
    if a.size == 0:
        return {f"p{q:g}": None for q in qs} | {"max": None}
    d = {f"p{q:g}": round(float(np.percentile(a, q)), 3) for q in qs}
    d["max"] = round(float(a.max()), 3)
    return d
