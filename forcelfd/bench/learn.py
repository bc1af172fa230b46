"""Bench section ``learn``: full training time and the GMRa step cost.

1. Training (MIFS-U plus the BIC sweep over 2-10 states) on a 40-demonstration ball-in-box set
   at the learning rate (50 Hz), with the fast E-step and with hmmlearn's own (the path before)
   in the same run, beside the same sweep on the undecimated 1 kHz data. Until
   recorded sessions exist the set is synthetic with the real shape (40 demonstrations of
   about 10 s at 1 kHz, 6 wrench inputs, 6 joint-velocity outputs; :func:`synthetic_ball_in_box`);
   set ``FORCELFD_BENCH_SESSIONS`` to a folder of sessions to bench on those instead.
2. GMRa ``step`` (N = 5, 3 inputs, 6 outputs) beside the ``gmr`` package's per-sample
   ``predict`` on the same mixture, in the same run.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

# 10 initial ball positions along the box edges (m, box frame), as in the paper's Fig. 2;
# the hole is in the middle of the +x wall.
_HALF = 0.1
_POSITIONS = [(-0.08, -0.08), (-0.08, 0.0), (-0.08, 0.08), (0.0, 0.08), (0.08, 0.08),
              (0.08, -0.08), (0.0, -0.08), (-0.04, -0.08), (-0.04, 0.08), (0.04, 0.08)]


def synthetic_ball_in_box(seed: int = 0, n_demos: int = 40, fs_hz: float = 1000.0,
                          speed: float = 0.5) -> list[tuple]:
    """Demonstrations of a scripted ball-in-box teacher on a point-mass ball model.

    The teacher tilts the box (joints 5 and 6) to drive the ball to the +x wall, then along it
    to the hole, as in the paper. The external wrench is the ball's weight at its position
    (sensor 5 cm below the floor) plus 0.02 N / 0.002 N m noise, low-passed at 7.5 Hz like the
    loop does; joints 1-4 carry small hand jitter. ``speed`` scales the teacher's tilt rates (0.5: demos
    of 6 to 14 s, 9.7 s on average). Returns ``[(t_ns, {"wrench_ext", "dq_cmd", "q", "q_cmd"}, labels)]`` at fs_hz.
    """
    from scipy import signal

    from ..filters import design_cls_lowpass

    rng = np.random.default_rng(seed)
    taps = design_cls_lowpass(75, 7.5, fs_hz, 0.01, 0.01).taps
    demos = []
    for m in range(n_demos):
        pos = _POSITIONS[m % len(_POSITIONS)]
        t_ns, w, dq, q = _teach_one(rng, pos, fs_hz, speed)
        w = signal.lfilter(taps, 1.0, w, axis=0)  # causal, like the loop's FIR
        q_cmd = q + dq / fs_hz
        labels = {"task": "ball-in-box", "initial_position": m % len(_POSITIONS) + 1,
                  "teacher_seed": seed, "success": True}
        demos.append((t_ns, {"wrench_ext": w, "dq_cmd": dq, "q": q, "q_cmd": q_cmd}, labels))
    return demos


def _teach_one(rng, pos, fs_hz, speed, max_s=30.0):
    dt, g, h, mass, drag = 1.0 / fs_hz, 9.81, 0.05, 0.2, 8.0
    px, py = pos[0] + rng.normal(0, 0.005), pos[1] + rng.normal(0, 0.005)
    vx = vy = 0.0
    tx = ty = 0.0  # box tilt about x (joint 5) and about y (joint 6), rad
    rate, tilt = 0.04 * speed * rng.uniform(0.8, 1.2), 0.04 * rng.uniform(0.8, 1.2)
    gain = 4.0 * speed
    phase, hold, n_max = 0, 0, int(max_s * fs_hz)
    rows_w, rows_d = [], []
    for _ in range(n_max):
        # the teacher reacts to where the ball is: tilt targets are smooth in its position
        if phase == 0:  # tilt about y until the ball rests on the +x wall
            goal6, goal5 = tilt * min(max((_HALF - px) / 0.03, 0.3), 1.0), 0.0
            if px >= _HALF - 1e-3:
                phase = 1
        elif phase == 1:  # keep it on the wall, tilt about x to roll it to the hole
            goal6, goal5 = 0.3 * tilt, tilt * min(max(py / 0.03, -1.0), 1.0)
            if abs(py) <= 0.005:
                phase = 2
        else:  # level the box while the ball drops out
            goal6 = goal5 = 0.0
            hold += 1
            if hold > 0.5 * fs_hz and abs(ty) < 2e-3 and abs(tx) < 2e-3:
                break
        d6 = min(max((goal6 - ty) * gain, -rate), rate)
        d5 = min(max((goal5 - tx) * gain, -rate), rate)
        ty += d6 * dt
        tx += d5 * dt
        # rolling ball (5/7 g sin) with viscous rolling friction, stopped by the walls
        vx += (5 / 7 * g * math.sin(ty) - drag * vx) * dt
        vy += (-5 / 7 * g * math.sin(tx) - drag * vy) * dt
        px, py = px + vx * dt, py + vy * dt
        if abs(px) > _HALF:
            px, vx = math.copysign(_HALF, px), 0.0
        if abs(py) > _HALF:
            py, vy = math.copysign(_HALF, py), 0.0
        fx, fy, fz = mass * g * math.sin(ty), -mass * g * math.sin(tx), -mass * g
        rows_w.append((fx, fy, fz, py * fz - h * fy, h * fx - px * fz, px * fy - py * fx))
        rows_d.append((d5, d6))
    n = len(rows_w)
    w = np.array(rows_w) + rng.normal(0, 1, (n, 6)) * [0.02, 0.02, 0.02, 0.002, 0.002, 0.002]
    # joints 1-4: slow hand jitter (an Ornstein-Uhlenbeck process, 0.01 rad/s)
    from scipy import signal

    jitter = signal.lfilter([math.sqrt(2 * 2.0 * dt)], [1, -(1 - 2.0 * dt)], rng.normal(0, 0.01, (n, 4)), axis=0)
    dq = np.hstack([jitter, np.array(rows_d)])
    q = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0]) + np.cumsum(dq, axis=0) * dt
    t_ns = np.arange(n, dtype=np.int64) * int(round(1e9 / fs_hz))
    return t_ns, w, dq, q


def run(seed: int = 0, quick: bool = False) -> dict:
    return {"training": bench_training(seed, quick), "gmra_step": bench_gmra_step(seed, quick)}


def _datasets(seed: int, quick: bool):
    """(dataset at the learning rate, the same demonstrations at 1 kHz, source description)."""
    from ..dataset import DatasetConfig, load_sessions, make_dataset, resample

    folder = os.environ.get("FORCELFD_BENCH_SESSIONS")
    if folder:
        return (load_sessions(folder, DatasetConfig(task="ball-in-box")), load_sessions(folder, DatasetConfig(task="ball-in-box", rate_hz=1000.0)),
                f"sessions in {folder}")
    n = 10 if quick else 40
    demos = synthetic_ball_in_box(seed, n_demos=n)
    out = []
    for rate in (50.0, 1000.0):
        cfg = DatasetConfig(task="ball-in-box", rate_hz=rate)
        parts = [resample("synthetic", i, lab, t, sig, cfg) for i, (t, sig, lab) in enumerate(demos)]
        out.append(make_dataset(parts, cfg))
    return out[0], out[1], f"synthetic: {n} demonstrations of the scripted teacher (forcelfd.bench.learn)"


def bench_training(seed: int, quick: bool) -> dict:
    """MIFS-U + BIC sweep at 50 Hz with the fast E-step and with hmmlearn's own (the path
    before, ``HMMConfig.estep="hmmlearn"``) in the same run, the chosen models compared;
    beside them the same sweep at 1 kHz (quick: one timed EM iteration per state count at
    each rate instead of the 1 kHz sweep)."""
    import dataclasses

    from ..learn import TrainSettings, train

    slow, fast_1k, source = _datasets(seed, quick)
    load_before = os.getloadavg()[0]  # other jobs on the shared cores slow everything here
    settings = TrainSettings(seed=seed, states=tuple(range(2, 7 if quick else 11)))
    cfg = settings.hmm
    reference = dataclasses.replace(settings, hmm=dataclasses.replace(cfg, estep="hmmlearn"))
    res_ref = train(slow, reference)
    res = train(slow, settings)
    seconds = {r: round(x.timings_s["mifs"] + x.timings_s["hmm_bic"], 3) for r, x in (("fast", res), ("ref", res_ref))}
    out = {"source": source, "demos": len(slow.demos), "samples_50hz": slow.n_samples,
           "samples_1khz": fast_1k.n_samples, "states": list(settings.states), "restarts": cfg.n_restarts,
           "probe_iter": cfg.probe_iter, "n_jobs": cfg.n_jobs, "estep": cfg.estep, "selected": res.mifs.selected_names,
           "best_states": res.bic.best.n_states, "load_average_before": round(load_before, 2),
           "em_iterations": [f.n_iter for f in res.bic.fits], "not_converged": res.bic.not_converged,
           "train_50hz_s": seconds["fast"],
           "train_50hz_em_cpu_s": round(sum(f.cpu_s for f in res.bic.fits), 3),
           "train_50hz_hmmlearn_estep_s": seconds["ref"],
           "train_50hz_hmmlearn_estep_em_cpu_s": round(sum(f.cpu_s for f in res_ref.bic.fits), 3),
           "ratio_hmmlearn_estep_over_fast": round(seconds["ref"] / seconds["fast"], 2),
           "same_model_as_hmmlearn_estep": _same_model(res, res_ref),
           "load_average_after": round(os.getloadavg()[0], 2), "target_s": 15.0}
    if quick:
        out.update(_em_iteration_costs(slow, fast_1k, res, settings))
        return out
    res_1k = train(fast_1k, settings)
    out.update({"train_1khz_s": round(res_1k.timings_s["mifs"] + res_1k.timings_s["hmm_bic"], 3),
                "best_states_1khz": res_1k.bic.best.n_states,
                "em_iterations_1khz": [f.n_iter for f in res_1k.bic.fits]})
    out["ratio_1khz_over_50hz"] = round(out["train_1khz_s"] / out["train_50hz_s"], 2)
    return out


def _same_model(a, b) -> dict:
    """Whether two training results chose the same inputs, state count and EM iterations, and
    how far their policies' states are apart (largest absolute difference, standardised units)."""
    pa, pb = a.policy, b.policy
    return {"inputs": a.mifs.selected_names == b.mifs.selected_names,
            "states": a.bic.best.n_states == b.bic.best.n_states,
            "em_iterations": [f.n_iter for f in a.bic.fits] == [f.n_iter for f in b.bic.fits],
            "max_abs_diff": {k: float(np.max(np.abs(getattr(pa, k) - getattr(pb, k))))
                             for k in ("means", "covars", "transmat", "priors")}
            if a.bic.best.n_states == b.bic.best.n_states else None}


def _em_iteration_costs(slow, fast_1k, res, settings) -> dict:
    """Seconds of one EM iteration per state count on the same inputs at 50 Hz and at 1 kHz."""
    from ..dataset import Scaler
    from ..hmm import HMMConfig, _new_model, _quiet_and_single_threaded

    per = {}
    for name, ds in (("50hz", slow), ("1khz", fast_1k)):
        X, _ = ds.inputs(res.mifs.selected)
        Z = Scaler.fit(np.hstack([X, ds.outputs()])).transform(np.hstack([X, ds.outputs()]))
        costs = []
        for n in settings.states:
            m = _new_model(n, len(Z), Z.shape[1], HMMConfig(), 0)
            m.init_params, m.n_iter = "", 1
            m.startprob_, m.transmat_ = np.full(n, 1 / n), np.full((n, n), 1 / n)
            m.means_ = Z[np.linspace(0, len(Z) - 1, n).astype(int)]
            m.covars_ = np.array([np.cov(Z.T)] * n)
            with _quiet_and_single_threaded():
                t0 = time.perf_counter()
                m.fit(Z, ds.lengths)
                costs.append(round(time.perf_counter() - t0, 4))
        per[name] = costs
    return {"em_iteration_s_50hz": per["50hz"], "em_iteration_s_1khz": per["1khz"],
            "ratio_1khz_over_50hz_per_iteration": round(sum(per["1khz"]) / sum(per["50hz"]), 2)}


def bench_gmra_step(seed: int, quick: bool) -> dict:
    """One GMRa / GMR step (N = 5, 3 inputs, 6 outputs) vs the gmr package's predict of one sample."""
    from ..bench import time_per_call_us
    from ..gmr import GMR, GMRa

    rng = np.random.default_rng(seed)
    n, dx, dy = 5, 3, 6
    d = dx + dy
    means = rng.standard_normal((n, d))
    a = rng.standard_normal((n, d, d))
    covars = np.array([x @ x.T / d + 0.3 * np.eye(d) for x in a])
    priors = rng.dirichlet(np.ones(n))
    A = rng.dirichlet(np.ones(n) * 2, size=n)
    in_idx, out_idx = np.arange(dx), np.arange(dx, d)
    gmra = GMRa(priors, A, means, covars, in_idx, out_idx)
    gmr_ours = GMR(priors, means, covars, in_idx, out_idx)
    xs = means[rng.integers(0, n, 64)][:, :dx] + rng.standard_normal((64, dx))
    it = _cycle(xs)
    reps, n_calls = (3, 2000) if quick else (7, 20000)
    ours = time_per_call_us(lambda: gmra.step(next(it)), n_calls, reps)
    ours_gmr = time_per_call_us(lambda: gmr_ours.step(next(it)), n_calls, reps)
    c0 = time.process_time_ns()
    for _ in range(n_calls):
        gmra.step(next(it))
    cpu_us = (time.process_time_ns() - c0) / n_calls / 1e3  # CPU time: less sensitive to other jobs
    out = {"n_states": n, "n_inputs": dx, "n_outputs": dy, "gmra_step_us": ours, "gmr_step_us": ours_gmr,
           "gmra_step_cpu_us": round(cpu_us, 3), "target_us": 20.0,
           "load_average": round(os.getloadavg()[0], 2)}
    try:
        from gmr import GMM
    except ImportError:
        out["gmr_package"] = "not installed (pip install gmr)"
        return out
    ref = GMM(n, priors, means, covars)
    theirs = time_per_call_us(lambda: ref.predict(in_idx, next(it)[None, :]), max(50, n_calls // 50), reps)
    out["gmr_package_predict_one_us"] = theirs
    out["ratio_gmr_package_over_gmra"] = round(theirs["best_us"] / ours["best_us"], 1)
    return out


def _cycle(rows):
    while True:
        yield from rows
