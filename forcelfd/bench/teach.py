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

``wall_clock`` (issue 27): the in-process wiring on the wall clock (SCHED_FIFO 50 pinned to
the last CPU where allowed), alternating runs: ``forcelfd teleop --realtime --in-process`` with
the scripted teacher alone, and ``forcelfd teach --realtime --in-process --live`` with both
learners (their steps in the slack before each tick, ``PolicySource.prepare_tick``; the SOGP's
updates in the slack) and the live view; per run the missed deadlines,
lateness and the compute stage (wall-clock time, preemptions included), and the p99 the
teaching adds.  ``wall_clock_device_process``: the same pairs in the device-process wiring
(the main run's: ``forcelfd teleop --realtime`` and ``forcelfd teach --realtime --live``, the
world, the teacher and the CAN nodes in their own process, pinned to the other CPU one
priority below), with per pair the ratios of teaching's compute p99 and missed deadlines to
teleoperation's, and whether the loop's targets (compute p99 <= 180 us, misses <= 0.01 %) hold
in each teaching run.  All four ways use one payload identified at the start.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from . import percentiles_us, rt_settings

# issue 27: the loop keeps its figures with the learners and the live view running
TARGET_COMPUTE_P99_US, TARGET_MISSED_PCT = 180.0, 0.01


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


def _wall_figures(loop) -> dict:
    timing = loop.stats.timing[: loop.stats.cycles]
    periods = loop.stats.cycles + loop.stats.skipped
    return {"cycles": int(len(timing)), "missed_deadlines": int(loop.stats.skipped),
            "missed_pct": round(100.0 * loop.stats.skipped / max(periods, 1), 4),
            "lateness_us": percentiles_us(timing[:, 0], (50, 99)), "compute_us": percentiles_us(timing[:, 2], (50, 99))}


def _wall_teleop(seconds: float, seed: int, out, payload, process: bool) -> dict:
    """``forcelfd teleop --realtime`` (``process``: the devices in their own process) or
    ``--in-process`` (the nodes in threads of the loop's process): the scripted teacher at the handle,
    no learner."""
    from ..app.device_process import ProcessTeachSession
    from ..app.teach import TeachConfig, TeachSession
    from ..loop import TIMING_COLUMNS

    n = int(seconds * 1000)
    config = TeachConfig(realtime=True, seed=seed, payload=payload, **rt_settings())
    session = ProcessTeachSession(config, out=out) if process else TeachSession(config, out=out)
    session.loop.stats.timing = np.zeros((n, TIMING_COLUMNS), np.int64)
    try:
        session.record(10_000, max_cycles=n)
    finally:
        session.close()
    return _wall_figures(session.loop)


def _wall_teach(folder, policy, start, seed, seconds: float, out, payload, process: bool) -> dict:
    """``forcelfd teach --realtime --live`` (``process`` False: ``--in-process``): both learners,
    the SOGP learning in the slack, the live view at 50 Hz (no client)."""
    from ..app.interactive import InteractiveConfig, InteractiveSession
    from ..loop import TIMING_COLUMNS

    n = int(seconds * 1000)
    cfg = InteractiveConfig(refit=False, max_trial_s=seconds, realtime=True, live=0, payload=str(payload),
                            in_process=not process, **rt_settings())
    with InteractiveSession(policy, [folder / "sessions"], cfg, seed=seed, out=out) as s:
        s.session.loop.stats.timing = np.zeros((n, TIMING_COLUMNS), np.int64)
        ticks = [0]
        for src in s.source.learners:
            src.add_tick_listener(lambda source, info: ticks.__setitem__(0, ticks[0] + 1))
        # trials from the same start until the run's cycles, as long as teleoperation's (the
        # learners take the ball out in about 1.4 s)
        trials = max(1, int(seconds))
        s.trials([start] * trials, [seed + k for k in range(trials)], max_cycles=n)
        # the learners' steps done in the slack before their tick (PolicySource.prepare_tick)
        return _wall_figures(s.session.loop) | {
            "trials": len(s.session.results), "learner_ticks": ticks[0],
            "ticks_prepared_in_slack": sum(src.prepared_ticks for src in s.source.learners)}


def bench_policy(folder: Path, seed: int = 0, start: int = 4) -> str:
    """The section's policy (also ``experiments/compare_trees.py``'s teach path): four scripted
    demonstrations from ``start`` recorded into ``folder / "sessions"`` (the teaching sessions'
    demonstrations folder) and trained at 2-3 states into ``folder / "policy.json"`` (its path)."""
    from ..app.experiments import record_training_set, train_policy
    from ..dataset import DatasetConfig, load_sessions
    from ..hmm import HMMConfig
    from ..learn import TrainSettings

    files, _ = record_training_set(folder / "sessions", 4, seed=seed + 1, n_jobs=1, positions=[start], max_demo_s=6)
    policy = str(folder / "policy.json")
    train_policy(load_sessions(files, DatasetConfig(task="ball-in-box")),
                 TrainSettings(states=(2, 3), hmm=HMMConfig(n_jobs=1)), Path(policy))
    return policy


def run(seed: int = 0, quick: bool = False) -> dict:
    rounds = 2 if quick else 5
    start = 4
    with tempfile.TemporaryDirectory(prefix="forcelfd-bench-teach-") as tmp:
        folder = Path(tmp)
        policy = bench_policy(folder, seed, start)
        ways = {"replay": lambda out: _replay(folder, policy, start, seed, out),
                "teach_gmra": lambda out: _teach(folder, policy, start, seed, out, ("gmra",)),
                "teach_gmra_sogp": lambda out: _teach(folder, policy, start, seed, out, ("gmra", "sogp"))}
        # the wall clock (SCHED_FIFO 50 pinned where allowed), rounds alternating: the loop's
        # figures with teaching (both learners, the SOGP in the slack) and the live view on,
        # against teleoperation alone on the same wiring; both wirings
        from ..app.replay import identify_payload_file

        payload = identify_payload_file(folder / "payload.json", seed=seed)
        seconds = 2.0 if quick else 6.0
        walls = {}
        for key, process in (("wall_clock", False), ("wall_clock_device_process", True)):
            wall = walls[key] = {"seconds_per_run": seconds, "teleop": [], "teach_and_live_view": []}
            for r in range(rounds if quick else 3):
                wall["teleop"].append(_wall_teleop(seconds, seed, folder / f"{key}-teleop-{r}.mcap", payload, process))
                wall["teach_and_live_view"].append(_wall_teach(folder, policy, start, seed, seconds,
                                                               folder / f"{key}-teach-{r}.mcap", payload, process))
            _pairs(wall)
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
    res.update(walls)
    return res


def _pairs(wall: dict) -> None:
    """Per alternating pair: what teaching adds to the compute p99, the ratios to teleoperation
    alone, and whether the loop's targets hold in the teaching run."""
    pairs = list(zip(wall["teleop"], wall["teach_and_live_view"]))
    wall["compute_p99_added_us"] = [round(b["compute_us"]["p99"] - a["compute_us"]["p99"], 1) for a, b in pairs]
    wall["compute_p99_ratio_teach_over_teleop"] = [round(b["compute_us"]["p99"] / a["compute_us"]["p99"], 3)
                                                   for a, b in pairs]
    wall["missed_ratio_teach_over_teleop"] = [round(b["missed_deadlines"] / a["missed_deadlines"], 3)
                                              if a["missed_deadlines"] else None for a, b in pairs]
    wall["teach_meets_loop_targets"] = [b["compute_us"]["p99"] <= TARGET_COMPUTE_P99_US
                                        and b["missed_pct"] <= TARGET_MISSED_PCT for _, b in pairs]
