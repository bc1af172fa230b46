"""Bench section ``teach``: what the arbitration adds to the 1 kHz loop's compute (issue 22).

The same trained start of ball-in-box, the same seed, run three ways in the same loop
(simulated clock, stage times from ``time.thread_time_ns``: the loop thread's CPU time, so
that the shared machine's preemptions, whole milliseconds at random cycles that dominate a
wall-clock p99 of all three alike, stay out): ``replay``, the GMRa policy
alone as the command source (``forcelfd.control.PolicySource``), the obvious baseline;
``teach_gmra``, the arbitrated source with the GMRa learner only (teacher absent: the
arbitration's own cost, the calibrated confidence, the cue renderer); ``teach_gmra_sogp``, both
learners, the SOGP's updates done at the tick (on the simulated clock; on the wall clock they go
to the slack).  Per way the compute stage's p50 / p99 / p99.9 per cycle over every cycle of the
trials, rounds interleaved; the differences against replay.  The policy is trained here on
four scripted demonstrations from the same start (a few seconds).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np


def _compute_us(path) -> np.ndarray:
    from ..session import SessionReader

    r = SessionReader(path)
    return np.concatenate([d.array("t_compute_ns")[:, 0] for d in r.demos]) / 1e3


def _replay(folder, policy, start, seed, out):
    from ..app.replay import ControllerSpec, ReplayConfig, ReplaySession

    with ReplaySession(ControllerSpec("policy", policy=policy), ReplayConfig(max_trial_s=6.0), seed=seed, out=out) as s:
        s.session.loop.stage_time_ns = time.thread_time_ns
        s.trials([start], [seed])


def _teach(folder, policy, start, seed, out, learners):
    from ..app.interactive import InteractiveConfig, InteractiveSession

    cfg = InteractiveConfig(learners=learners, refit=False, max_trial_s=6.0)
    with InteractiveSession(policy, [folder / "sessions"], cfg, seed=seed, out=out) as s:
        s.session.loop.stage_time_ns = time.thread_time_ns
        s.trials([start], [seed])


def run(seed: int = 0, quick: bool = False) -> dict:
    from ..app.experiments import record_training_set, train_policy
    from ..dataset import DatasetConfig, load_sessions
    from ..hmm import HMMConfig
    from ..learn import TrainSettings

    rounds = 2 if quick else 5
    start = 4
    with tempfile.TemporaryDirectory(prefix="forcelfd-bench-teach-") as tmp:
        folder = Path(tmp)
        files, _ = record_training_set(folder / "sessions", 4, seed=seed + 1, n_jobs=1, positions=[start], max_demo_s=6)
        policy = str(folder / "policy.json")
        train_policy(load_sessions(files, DatasetConfig(task="ball-in-box")),
                     TrainSettings(states=(2, 3), hmm=HMMConfig(n_jobs=1)), Path(policy))
        ways = {"replay": lambda out: _replay(folder, policy, start, seed, out),
                "teach_gmra": lambda out: _teach(folder, policy, start, seed, out, ("gmra",)),
                "teach_gmra_sogp": lambda out: _teach(folder, policy, start, seed, out, ("gmra", "sogp"))}
        samples: dict = {name: [] for name in ways}
        k = 0
        for _ in range(rounds):
            for name, fn in ways.items():
                out = folder / f"{name}-{k}.mcap"
                k += 1
                fn(out)
                samples[name].append(_compute_us(out))
    res = {"rounds": rounds, "start": start}
    for name, chunks in samples.items():
        a = np.concatenate(chunks)
        res[name] = {"cycles": int(a.size), "p50_us": round(float(np.percentile(a, 50)), 2),
                     "p99_us": round(float(np.percentile(a, 99)), 2),
                     "p999_us": round(float(np.percentile(a, 99.9)), 2)}
    for name in ("teach_gmra", "teach_gmra_sogp"):
        res[f"{name}_minus_replay_us"] = {q: round(res[name][q] - res["replay"][q], 2) for q in ("p50_us", "p99_us")}
    return res
