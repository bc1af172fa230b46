"""SAIL's exploration (seed 004, Algorithm 1): perturb, simulate, select, execute, label.

From one recorded demonstration: keyframes, ``perturbations`` perturbed keyframe sets
(:mod:`forcelfd.explore`), each **simulated** physics-only in the task's MuJoCo world (its
runner and trial runner, :meth:`forcelfd.task.Task.trials`: the same scene, no CAN loop; the
effect is the trial runner's ``scene()`` at the end: ball-in-box the ball's position in the
box, pouring the fluid's levels), ranked by the value score and the top 25 % kept.  The kept
ones (or all, ``execute="all"``) are then **executed in closed loop**: each a replay trial
(:func:`forcelfd.app.replay.run_trial`) whose controller follows the keyframes
(:class:`KeyframeSpec`), recorded as a session whose labels are the simulation's truth (in
the place of SAIL's co-present human).  ``forcelfd explore`` writes the results, SAIL's Fig. 4
and, over the executions, the success model's ROC and the label-choice learning curves.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError, DataError
from ..registry import get_task

EXECUTE = ("top", "all", "none")


@dataclass(frozen=True)
class ExploreConfig:
    """``keyframes`` K of the demonstration; ``perturbations`` N (SAIL: 40); ``alpha`` of
    eq. 3 (SAIL: 0.3); ``keep``: the fraction kept (SAIL: 0.25); ``rot_rad`` / ``trans_m``:
    the perturbation ranges (None: scaled to the demonstration, :func:`forcelfd.explore.task_ranges`);
    ``hold_s``: the last keyframe held this long; ``execute``: which perturbations run in
    closed loop ("top", "all", "none"); ``tail_s``: a closed-loop trial records this long
    after success."""

    task: str = "ball-in-box"
    keyframes: int = 5
    perturbations: int = 40
    alpha: float = 0.3
    keep: float = 0.25
    rot_rad: float | None = None
    trans_m: float | None = None
    hold_s: float = 1.5
    execute: str = "top"
    tail_s: float = 1.0

    def __post_init__(self):
        get_task(self.task)
        if not 2 <= self.keyframes <= 50:
            raise ConfigError(f"keyframes must be in [2, 50], got {self.keyframes}")
        if not 1 <= self.perturbations <= 10_000:
            raise ConfigError(f"perturbations must be in [1, 10000], got {self.perturbations}")
        if not (0 <= self.alpha <= 1) or not (0 < self.keep <= 1):
            raise ConfigError(f"alpha must be in [0, 1] and keep in (0, 1], got {self.alpha}, {self.keep}")
        for name in ("rot_rad", "trans_m"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.execute not in EXECUTE:
            raise ConfigError(f"execute must be one of {', '.join(EXECUTE)}, got {self.execute!r}")
        if not (0 <= self.hold_s <= 10 and 0 <= self.tail_s <= 10):
            raise ConfigError("hold_s and tail_s must be in [0, 10] s")


@dataclass(frozen=True)
class Keyframes:
    """``Q`` (K, nq) joint configurations at ``t_s`` (K,) from the demonstration's start,
    its ``start`` (the task's start label) and ``labels``."""

    Q: np.ndarray
    t_s: np.ndarray
    start: object
    labels: dict = field(default_factory=dict)


def demo_keyframes(path, index: int, k: int, task: str) -> Keyframes:
    """K keyframes of demonstration ``index`` of a session: its commanded joints
    (``q_cmd``) at evenly spaced times."""
    from ..explore import keyframe_indices
    from ..session import SessionReader

    reader = SessionReader(path)
    demos = [d for d in reader.demos if d.index == index]
    if not demos or not demos[0].complete:
        raise DataError(f"{path} has no complete demonstration {index} (it has {len(reader.demos)})")
    d = demos[0]
    if d.labels.get("task") != task:
        raise ConfigError(f"demonstration {index} of {path} is {d.labels.get('task')!r}, not {task}")
    t = get_task(task)
    start = d.labels.get(t.start_label)
    if start == "random" and d.labels.get("start_xy") is not None:
        start = list(d.labels["start_xy"])
    idx = keyframe_indices(len(d), k)
    Q = d.array("q_cmd")[idx]
    t_s = (d.t_ns[idx] - d.t_ns[0]) * 1e-9
    return Keyframes(Q, t_s, start, d.labels)


# --------------------------------------------------------------------------- simulation


@dataclass(frozen=True)
class SimItem:
    """One physics-only simulation (picklable): the task, keyframes and times, the start and seed."""

    task: str
    Q: np.ndarray
    t_s: np.ndarray
    start: object
    seed: int
    hold_s: float


def simulate(item: SimItem) -> dict:
    """Follow the keyframes physics-only in the task's world: ``effect`` (the trial runner's
    ``scene()`` at the end), ``success`` (the trial runner's check said so at some step;
    None when it decides only with a controller acting) and ``wall_s``."""
    from ..explore import joint_trajectory

    t0 = time.perf_counter()
    task = get_task(item.task)
    runner = task.runner(task.default_teleop(), item.seed)
    labels = {"task": item.task, **task.trial_labels(item.start, item.seed)}
    trials = task.trials(runner, None, [labels], 0.0)
    trials.start(labels)
    world = runner.world
    traj = joint_trajectory(np.asarray(item.Q), np.asarray(item.t_s), world.timestep_ns * 1e-9, item.hold_s)
    success = None
    for q in traj:
        world.set_q_target(q)
        world.step()
        end = trials.task_check(1e6, 0.0)
        if end is not None and end.get("success"):
            success = True
    return {"effect": np.asarray(trials.scene(), dtype=float).tolist(), "success": success,
            "wall_s": round(time.perf_counter() - t0, 3)}


# --------------------------------------------------------------------------- closed loop


class KeyframeController:
    """Follows a joint trajectory (T, nq) sampled every ``dt_s``: at each tick the target
    one tick ahead (a next-target controller, as a pouring policy); the last held."""

    output = "target"

    def __init__(self, targets: np.ndarray, dt_s: float, rate_hz: float = 50.0):
        self.targets, self.rate_hz = np.asarray(targets, dtype=float), float(rate_hz)
        self._every = max(1, int(round(1.0 / (rate_hz * dt_s))))
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def step(self, wrench_ext, q, R_world_sensor):
        self._k += 1
        return self.targets[min(self._k * self._every, len(self.targets) - 1)], None


@dataclass(frozen=True)
class KeyframeSpec:
    """A replay controller that follows keyframes (what :class:`forcelfd.app.replay.ReplaySession`
    builds: ``build``, ``describe``, ``label``)."""

    Q: np.ndarray
    t_s: np.ndarray
    hold_s: float
    name: str = "keyframes"
    perturbation: tuple = ()

    @property
    def label(self) -> str:
        return self.name

    def build(self, session):
        from ..explore import joint_trajectory

        dt = session.world.timestep_ns * 1e-9
        return KeyframeController(joint_trajectory(np.asarray(self.Q), np.asarray(self.t_s), dt, self.hold_s), dt)

    def describe(self) -> dict:
        return {"kind": "keyframes", "name": self.name, "perturbation": list(self.perturbation),
                "keyframes_q": np.asarray(self.Q).tolist(), "keyframes_t_s": np.asarray(self.t_s).tolist()}


# --------------------------------------------------------------------------- the run


def explore(session, demo: int, out, config: ExploreConfig = ExploreConfig(), seed: int = 0, jobs: int = 1,
            progress: bool = True, payload: str | None = None, overwrite: bool = False) -> dict:
    """Algorithm 1's first two steps and the executions: returns the results (also written
    to ``out/results.json``), the execution sessions in ``out/executions``."""
    from pathlib import Path

    from ..explore import (action_distance, draw_perturbation, effect_distance, perturbed_keyframes, task_ranges,
                           top_fraction, value_scores)
    from ..parallel import run_parallel, trial_seed
    from ..robot import load_arm
    from .replay import ReplayConfig, TrialSpec, identify_payload_file, run_trial

    out = Path(out)
    kf = demo_keyframes(session, demo, config.keyframes, config.task)
    out.mkdir(parents=True, exist_ok=True)  # after the demonstration is read: a bad one leaves nothing
    arm = load_arm()
    rot, trans = task_ranges(arm, kf.Q)
    rot = rot if config.rot_rad is None else config.rot_rad
    trans = trans if config.trans_m is None else config.trans_m
    rng = np.random.default_rng(trial_seed(seed, "explore", 0))
    perts, keys, residuals = [], [], []
    for _ in range(config.perturbations):
        p = draw_perturbation(rng, config.keyframes, rot, trans)
        Q1, res = perturbed_keyframes(arm, kf.Q, p)
        perts.append(p)
        keys.append(Q1)
        residuals.append(res)
    sim_seed = trial_seed(seed, "explore-sim", 0)  # one scene for all: the effect is the action's
    items = [SimItem(config.task, kf.Q, kf.t_s, kf.start, sim_seed, config.hold_s)]
    items += [SimItem(config.task, Q1, kf.t_s, kf.start, sim_seed, config.hold_s) for Q1 in keys]
    sims = run_parallel(simulate, items, jobs, progress=progress, label="simulations")
    e0 = sims[0]["effect"]
    d_a = np.array([action_distance(arm, kf.Q, Q1) for Q1 in keys])
    d_e = np.array([effect_distance(e0, s["effect"]) for s in sims[1:]])
    psi = value_scores(d_a, d_e, config.alpha)
    top = top_fraction(psi, config.keep)
    rows = []
    for i, (p, s) in enumerate(zip(perts, sims[1:])):
        rows.append({"index": i, "perturbation": p.describe(), "ik_residual": residuals[i], "d_a": float(d_a[i]),
                     "d_e": float(d_e[i]), "d_a0": float(d_a[i] / d_a.max()) if d_a.max() > 0 else 0.0,
                     "d_e0": float(d_e[i] / d_e.max()) if d_e.max() > 0 else 0.0, "psi": float(psi[i]),
                     "top": bool(top[i]), "sim_success": s["success"], "effect": s["effect"], "keyframes_q": keys[i].tolist()})
    from scipy.stats import spearmanr

    rho = spearmanr(d_a, d_e)
    doc = {"task": config.task, "session": str(session), "demo": demo, "start": kf.start, "seed": seed,
           "config": {k: getattr(config, k) for k in config.__dataclass_fields__},
           "ranges": {"rot_rad": rot, "trans_m": trans}, "keyframes_t_s": kf.t_s.tolist(),
           "original": {"success": sims[0]["success"], "effect": e0},
           "spearman": {"rho": float(rho.statistic), "p": float(rho.pvalue), "n": len(d_a)},
           "perturbations": rows}
    chosen = [r for r in rows if r["top"] or config.execute == "all"] if config.execute != "none" else []
    if chosen:
        folder = out / "executions"
        folder.mkdir(parents=True, exist_ok=True)
        payload = payload or str(identify_payload_file(out / "payload.json", config.task, seed, overwrite=overwrite))
        dur = float(kf.t_s[-1]) + config.hold_s
        cfg = ReplayConfig(task=config.task, max_trial_s=dur + 0.5, tail_s=config.tail_s, confidence_threshold=0.0,
                           payload=payload)
        specs = [TrialSpec(KeyframeSpec(kf.Q, kf.t_s, config.hold_s, "original"), kf.start,
                           trial_seed(seed, "explore-exec", 0), cfg, out=str(folder / "original.mcap"),
                           labels={"perturbation_index": -1}, overwrite=overwrite)]
        specs += [TrialSpec(KeyframeSpec(np.array(r["keyframes_q"]), kf.t_s, config.hold_s, f"perturbation-{r['index']}",
                                         tuple(tuple(sorted(d.items())) for d in r["perturbation"])),
                            kf.start, trial_seed(seed, "explore-exec", r["index"] + 1), cfg,
                            out=str(folder / f"perturbation-{r['index']:03d}.mcap"),
                            labels={"perturbation_index": r["index"]}, overwrite=overwrite) for r in chosen]
        done = run_parallel(run_trial, specs, jobs, progress=progress, label="executions")
        doc["executions"] = [{k: v for k, v in r.items() if k in ("perturbation_index", "success", "outcome", "time_s",
                                                                   "session", "wall_s", "poured_ml")} for r in done]
    return doc


__all__ = ["EXECUTE", "ExploreConfig", "KeyframeController", "KeyframeSpec", "Keyframes", "SimItem",
           "demo_keyframes", "explore", "simulate"]
