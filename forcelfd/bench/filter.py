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


def _per_sample(taps, n_channels, rng, n, repeat) -> dict:
    x = rng.normal(size=(max(n, 1000), n_channels))
    rows = list(x)
    fir, out = StreamingFIR(taps, n_channels), np.empty(n_channels)
    nxt = itertools.cycle(rows).__next__  # C-level, so the harness adds the same little to all
    ours = time_per_call_us(lambda: fir.step(nxt(), out=out), n, repeat)
    fir_alloc = StreamingFIR(taps, n_channels)
    nxt = itertools.cycle(rows).__next__
    ours_alloc = time_per_call_us(lambda: fir_alloc.step(nxt()), n, repeat)
    zi = {"z": np.zeros((taps.size - 1, n_channels))}
    nxt = itertools.cycle([r[None, :] for r in rows]).__next__

    def lfilter_step():
        y, zi["z"] = signal.lfilter(taps, 1.0, nxt(), axis=0, zi=zi["z"])
        return y

    theirs = time_per_call_us(lfilter_step, n, repeat)
    t0 = time.perf_counter_ns()
    ref = signal.lfilter(taps, 1.0, x, axis=0)
    block_us = (time.perf_counter_ns() - t0) / x.shape[0] / 1e3
    check = StreamingFIR(taps, n_channels)
    diff = max(float(np.max(np.abs(check.step(s) - r))) for s, r in zip(x[:500], ref[:500]))
    return {
        "step_out_us": ours,
        "step_alloc_us": ours_alloc,
        "lfilter_per_sample_us": theirs,
        "lfilter_block_us_per_sample": round(block_us, 4),
        "speedup_vs_lfilter_per_sample": round(theirs["best_us"] / ours["best_us"], 1),
        "cost_vs_block_floor": round(ours["best_us"] / max(block_us, 1e-6), 1),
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
    n, repeat = (2000, 3) if quick else (20000, 5)
    ch6 = _per_sample(taps, 6, rng, n, repeat)
    ch12 = _per_sample(taps, 12, rng, n, repeat)
    return {
        "taps": int(taps.size),
        "channels_6": ch6,
        "channels_12": ch12,
        "target_us_6ch": TARGET_US_6CH,
        "meets_target_6ch": ch6["step_out_us"]["best_us"] <= TARGET_US_6CH,
        "design": _design_time(3 if quick else 10),
    }
