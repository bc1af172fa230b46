"""Bench section ``filter``: the loop's low-pass per sample, and the CLS design time.

Per-sample cost of :meth:`StreamingFIR.step` on 6 and 12 channels against the obvious
alternative, ``scipy.signal.lfilter`` called once per sample with its state ``zi`` carried,
and against ``lfilter`` over a whole block (a floor no per-sample filter can beat).  The
outputs are compared too.  Design time of the CLS exchange against ``scipy.signal.firwin``
(a window design of the same length, the quickest design scipy offers).
"""

from __future__ import annotations

import itertools
import time

import numpy as np
from scipy import signal

from ..filters import StreamingFIR, design_cls_lowpass
from . import time_per_call_us

TARGET_US_6CH = 10.0


def _interleaved(fns: dict, n: int, rounds: int) -> dict:
    """Per-call microseconds of each callable, timed round by round in turn so that load from
    other jobs falls on all alike; best and median round."""
    times = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            times[name].append(time_per_call_us(fn, n, repeat=1)["best_us"])
    return {name: {"best_us": min(t), "median_us": round(float(np.median(t)), 3)} for name, t in times.items()}


def _per_sample(taps, n_channels, rng, n, rounds) -> dict:
    x = rng.normal(size=(max(n, 1000), n_channels))
    rows = list(x)
    fir, fir_alloc, out = StreamingFIR(taps, n_channels), StreamingFIR(taps, n_channels), np.empty(n_channels)
    # itertools' C-level __next__ feeds a new sample per call and adds the same little to all
    nxt_a, nxt_b = itertools.cycle(rows).__next__, itertools.cycle(rows).__next__
    nxt_c = itertools.cycle([r[None, :] for r in rows]).__next__
    zi = {"z": np.zeros((taps.size - 1, n_channels))}

    def lfilter_step():
        y, zi["z"] = signal.lfilter(taps, 1.0, nxt_c(), axis=0, zi=zi["z"])
        return y

    t = _interleaved(
        {"step_out": lambda: fir.step(nxt_a(), out=out), "step_alloc": lambda: fir_alloc.step(nxt_b()),
         "lfilter_per_sample": lfilter_step},
        n, rounds,
    )
    block = []
    for _ in range(rounds):
        t0 = time.perf_counter_ns()
        ref = signal.lfilter(taps, 1.0, x, axis=0)
        block.append((time.perf_counter_ns() - t0) / x.shape[0] / 1e3)
    block_us = min(block)
    check = StreamingFIR(taps, n_channels)
    diff = max(float(np.max(np.abs(check.step(s) - r))) for s, r in zip(x[:500], ref[:500]))
    return {
        "step_out_us": t["step_out"],
        "step_alloc_us": t["step_alloc"],
        "lfilter_per_sample_us": t["lfilter_per_sample"],
        "lfilter_block_us_per_sample": round(block_us, 4),
        "speedup_vs_lfilter_per_sample": round(t["lfilter_per_sample"]["best_us"] / t["step_out"]["best_us"], 1),
        "cost_vs_block_floor": round(t["step_out"]["best_us"] / max(block_us, 1e-6), 1),
        "max_abs_diff_vs_lfilter": diff,
    }


def _design_time(repeat) -> dict:
    def best_ms(fn):
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return round(1e3 * min(times), 3)

    cls_ms = best_ms(lambda: design_cls_lowpass(75, 7.5, 1000.0, 0.01, 0.01))
    firwin_ms = best_ms(lambda: signal.firwin(76, 7.5, fs=1000.0))
    return {"cls_design_ms": cls_ms, "firwin_design_ms": firwin_ms, "cls_vs_firwin": round(cls_ms / firwin_ms, 1)}


def run(seed: int = 0, quick: bool = False) -> dict:
    rng = np.random.default_rng(seed)
    taps = design_cls_lowpass().taps
    n, rounds = (1000, 3) if quick else (4000, 15)
    ch6 = _per_sample(taps, 6, rng, n, rounds)
    ch12 = _per_sample(taps, 12, rng, n, rounds)
    return {
        "taps": int(taps.size),
        "channels_6": ch6,
        "channels_12": ch12,
        "target_us_6ch": TARGET_US_6CH,
        "meets_target_6ch": ch6["step_out_us"]["best_us"] <= TARGET_US_6CH,
        "design": _design_time(3 if quick else 10),
    }
