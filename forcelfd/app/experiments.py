"""The paper's experiments (section 6) in the simulation: what runs, in which order, into which files.

Ball-in-box (:func:`evaluate`): the MIFS-U assessment (Fig. 12), the trials of Fig. 16 from
the ten positions and random starts for the teacher, GMRa, GMR, the hand-coded and the random
controllers, the model-size experiment and the targets.  Pouring (:func:`evaluate_pouring`):
drinks from trained, interpolated and extrapolated fill levels (Figs. 17, 18).  The training
sets: :func:`record_training_set`, :func:`record_pouring_set`.

Trials are :class:`forcelfd.app.replay.TrialSpec` s run by :func:`forcelfd.parallel.run_parallel`
(ball-in-box through :func:`forcelfd.app.replay.run_trials_once`: a trial two cells share, such
as the model-size cell of the size BIC chose and the GMRa cell, runs once) with seeds from
:func:`forcelfd.parallel.trial_seed`; the statistics are
:mod:`forcelfd.stats`', the tables :mod:`forcelfd.tables`' and the figures
:mod:`forcelfd.figures`'.
"""

from __future__ import annotations


from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError, check_number
from ..figures import (figure, plot_poured_volumes, plot_rmse_per_joint, plot_success_by_start,
                       plot_success_by_states, plot_tilt_trajectories, plot_time_by_start)
from ..jsonio import json_default
from ..learn import TrainSettings, train
from ..parallel import check_backend, run_parallel, trial_seed
from ..provenance import run_versions
from ..stats import (greater_p_value, interval, mcnemar_exact, median_ratio, rate, successes, summarize,
                     trajectory_rmse, trials_of)
from ..tables import (markdown_table, mean_sd, mifs_table, pct, positions_table, rate_cell, scores_table,
                      states_table, targets_table)
from ..task import demo_schedule
from ..tasks.pouring_task import PouringRunner, PourTrials
from .replay import (ControllerSpec, ReplayConfig, ReplaySession, TrialSpec, identify_payload_file, run_trial,
                     run_trials_once)
from .teach import TeachConfig, TeachSession

EXPERIMENTS = ("mifs", "ball-in-box", "states", "pouring")
POUR_CONDITIONS = ("trained", "interpolated", "extrapolated")
BALL_EXPERIMENTS = ("mifs", "ball-in-box", "states")
KEEP = ("all", "failures", "none")
POSITIONS = tuple(range(1, 11))


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class EvalConfig:
    """What ``forcelfd evaluate`` runs.

    ``experiments``: any of :data:`EXPERIMENTS`.  ``trials_per_position``: trials per
    controller and initial position (the paper: four demonstrations per position).
    ``random_trials``: random starts for the learned policies and the teacher;
    ``baseline_random_trials``: for the hand-coded and random controllers.
    ``state_counts``: HMM sizes of the model-size experiment, each replayed
    ``state_trials_per_position`` times from each of the ten positions and from
    ``state_random_trials`` random starts.  A ball-in-box trial runs until the
    ball is out or ``eventual_s`` has passed, with no stall rule (``stall_s`` 0): the paper's
    scoring, Fig. 16 (the robot keeps trying, a ball that passed the hole comes back, and the
    time of the eventual success is reported; the paper gives no limit and its robot "was
    able to accomplish the desired goal in every test").  ``max_trial_s``: the strict limit,
    scored from the same trials (a success by then).  ``eventual_s`` defaults to 300 s and
    ``stall_s`` to never, as measured (docs/notes/2026-12-24-eventually-at-300-s.md): of the
    default policy's 200 random starts, 17 of the 20 that a 60 s limit timed out took the
    ball out at 61-243 s, and each of its 4 stalls under a 5 s rule was a slow creep that
    took the ball out within 24 s without the rule.  ``stall_s`` is the stall rule's window
    for ball-in-box (:class:`forcelfd.app.replay.ReplayConfig`; 0: never);
    ``pouring_stall_s`` pouring's (the replay's 5 s: a bottle upright with nothing poured).
    ``n_jobs`` / ``backend`` / ``address``: the trial runner's
    (:func:`forcelfd.parallel.run_parallel`; a Ray or Dask cluster's address, docs/cluster.md).
    ``sessions``: which trial sessions to keep ("all", "failures", "none").  ``train``: the
    training settings (the paper's defaults).
    ``joint_inputs``: ball-in-box joint positions also taken as inputs (``(4, 6)``: the box's
    pitch and roll; default none, the paper's wrench alone; :class:`forcelfd.dataset.DatasetConfig`).
    ``end_at_success``: ball-in-box demonstrations end at their labelled success, without the
    recorded tail (``DatasetConfig.end_at_success``; None: the task's default, on; kept as the
    value it resolves to).
    """

    experiments: tuple = EXPERIMENTS
    trials_per_position: int = 4
    random_trials: int = 100
    baseline_random_trials: int = 20
    state_counts: tuple = tuple(range(2, 10))
    state_random_trials: int = 10
    state_trials_per_position: int = 1
    max_trial_s: float = 20.0
    eventual_s: float = 300.0
    stall_s: float = 0.0
    pouring_stall_s: float = ReplayConfig.stall_s
    pouring_trials: int = 2
    pouring_conditions: tuple = POUR_CONDITIONS
    pouring_max_trial_s: float = 25.0
    payload: str | None = None
    pouring_payload: str | None = None
    n_jobs: int = 2
    backend: str = "loky"
    address: str | None = None
    seed: int = 0
    sessions: str = "failures"
    train: TrainSettings = field(default_factory=TrainSettings)
    joint_inputs: tuple = ()
    end_at_success: bool | None = None

    def __post_init__(self):
        from ..dataset import DatasetConfig

        ball = DatasetConfig(task="ball-in-box", joint_inputs=self.joint_inputs,
                             end_at_success=self.end_at_success)  # checked before anything runs
        object.__setattr__(self, "end_at_success", ball.end_at_success)  # the value used, in results.json
        unknown = set(self.experiments) - set(EXPERIMENTS)
        if unknown:
            raise ConfigError(f"unknown experiment(s) {', '.join(sorted(unknown))}; choose from {', '.join(EXPERIMENTS)}")
        for name in ("trials_per_position", "random_trials", "baseline_random_trials", "state_random_trials",
                     "state_trials_per_position", "pouring_trials"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ConfigError(f"{name} must be an integer >= 0, got {v!r}")
        bad = set(self.pouring_conditions) - set(POUR_CONDITIONS)
        if bad or not self.pouring_conditions:
            raise ConfigError(f"pouring conditions must be among {', '.join(POUR_CONDITIONS)}, got "
                              f"{', '.join(self.pouring_conditions) or 'none'}")
        if not self.state_counts or min(self.state_counts) < 1:
            raise ConfigError(f"state_counts must be positive, got {self.state_counts!r}")
        if self.sessions not in KEEP:
            raise ConfigError(f"sessions must be one of {', '.join(KEEP)}, got {self.sessions!r}")
        check_backend(self.backend, self.address)
        for name in ("max_trial_s", "eventual_s", "pouring_max_trial_s"):  # named as the user gave them
            check_number(getattr(self, name), name, unit="seconds")
        ReplayConfig(max_trial_s=self.max_trial_s)
        ReplayConfig(max_trial_s=self.eventual_s, stall_s=self.stall_s)
        if self.eventual_s < self.max_trial_s:
            raise ConfigError(f"the eventual limit ({self.eventual_s} s) must be at least the strict one "
                              f"({self.max_trial_s} s): the strict score is taken from the same trials")
        ReplayConfig(task="pouring", max_trial_s=self.pouring_max_trial_s, stall_s=self.pouring_stall_s)


# --------------------------------------------------------------------------- training


def group_key(task: str) -> str:
    """The label that tells demonstrations' starting conditions apart."""
    return "initial_position" if task == "ball-in-box" else "fill_level"


def train_policy(dataset, settings: TrainSettings, path: Path, regression: str | None = None):
    """Train (:func:`forcelfd.learn.train`) and save the policy; returns the TrainResult."""
    if regression is not None:
        settings = replace(settings, regression=regression)
    result = train(dataset, settings)
    result.policy.save(path)
    return result


# --------------------------------------------------------------------------- Fig. 12: MIFS-U assessment


MIFS_CASES = ("all inputs", "MIFS-U", "most relevant")


def feasible_states(states, n_samples: int, n_dims: int) -> tuple:
    """The state counts of ``states`` that ``forcelfd.hmm`` will fit on ``n_samples`` samples
    of ``n_dims`` dimensions (at least two samples per free parameter); at least the smallest."""
    from ..hmm import n_free_parameters

    ok = tuple(n for n in states if n_samples >= 2 * n_free_parameters(n, n_dims))
    return ok or (min(states),)


def held_out_split(dataset) -> tuple[list, list]:
    """(train, held out): the first demonstration of every starting condition is held out."""
    key, seen, train, test = group_key(dataset.task), set(), [], []
    for d in dataset.demos:
        g = d.labels.get(key)
        (train if g in seen else test).append(d)
        seen.add(g)
    if not train:
        raise ConfigError("the MIFS-U assessment needs two demonstrations of some starting condition")
    return train, test


def reproduce_offline(policy, demo) -> tuple[np.ndarray, np.ndarray]:
    """(predicted, demonstrated) joint trajectories (T, 6) rad of ``demo`` from its recorded
    wrench.  Ball-in-box: both velocity sequences integrated at the learning rate from 0;
    pouring: the policy's next targets fed back as its joint-state input (q_1 from the demo),
    less the arm's static servo sag (:func:`servo_sag`): the position servos hold a loaded joint
    short of its target, and a policy that learned ``q_cmd(t + 1) - q(t)`` learned that offset
    too; fed back undiminished it would integrate into a drift no arm shows."""
    policy.reset()
    if policy.output_signal == "dq_cmd":  # joint inputs (--joint-inputs), if any: the recorded ones
        Y = np.array([policy.step(policy.inputs_from(**{demo.wrench_signal: w}, q=q))
                      for w, q in zip(demo.wrench, _q_rows(policy, demo))])
        dt = 1.0 / policy.rate_hz
        return np.cumsum(Y, axis=0) * dt, np.cumsum(demo.outputs, axis=0) * dt
    q, Y, sag = demo.state[0], np.empty_like(demo.outputs), servo_sag(demo)
    for t, w in enumerate(demo.wrench):
        Y[t] = policy.step(policy.inputs_from(**{demo.wrench_signal: w}, q=q))
        q = Y[t] - sag
    return Y, demo.outputs


def servo_sag(demo) -> np.ndarray:
    """(6,) rad: the median over a pouring demonstration of ``q_cmd(t + 1) - q(t + 1)``, how
    far the arm's servos stayed from their targets (the dynamic lag of a moving joint is
    brief, so the median is the static part)."""
    if len(demo) < 2:
        return np.zeros(demo.outputs.shape[1])
    return np.median(demo.outputs[:-1] - demo.state[1:], axis=0)


def rmse_deg(policy, demos) -> np.ndarray:
    """(6,) mean over ``demos`` of each joint's trajectory RMSE, degrees."""
    per = [trajectory_rmse(*reproduce_offline(policy, d)) for d in demos]
    return np.degrees(np.mean(per, axis=0))


def mifs_experiment(dataset, settings: TrainSettings, folder: Path, prefix: str = "") -> dict:
    """Fig. 12: RMSE per joint on held-out demonstrations for all six inputs, the MIFS-U
    subset and the single most relevant input (three HMMs, each chosen by BIC)."""
    from ..mifs import MIFSConfig

    train_demos, test = held_out_split(dataset)
    ds = replace(dataset, demos=train_demos)
    m = settings.mifs
    fixed = [replace(settings, mifs=MIFSConfig(k=k, bins=m.bins, strategy=m.strategy, beta=m.beta,
                                               conditioning=m.conditioning)) for k in (len(dataset.candidate_names), 1)]
    cases = {}
    n_out, n_state = len(dataset.output_names), len(dataset.state_names)
    fixed[0] = replace(fixed[0], states=feasible_states(settings.states, ds.n_samples,
                                                        len(dataset.candidate_names) + n_state + n_out))
    for case, s in zip(MIFS_CASES, (fixed[0], settings, fixed[1])):
        result = train_policy(ds, s, folder / f"{prefix}mifs-{case.replace(' ', '_').lower()}.json")
        cases[case] = {"inputs": result.mifs.selected_names, "states": result.bic.best.n_states,
                       "rmse_deg": rmse_deg(result.policy, test).round(4).tolist()}
    return {"held_out": [f"{d.session} demo {d.index}" for d in test], "n_train": len(train_demos), "cases": cases}


# --------------------------------------------------------------------------- trials


# the multimap regressions' rows (docs/multimap.md), beside GMRa and GMR on the same states
OWN_LABELS = {"switch": "switch", "roger": "ROGER"}


def controllers(policy_path, regression: str | None = None) -> dict[str, ControllerSpec]:
    """The five of Fig. 16 (plain GMR added): the teacher, the learned GMRa and GMR on the same
    HMM, the hand-coded if-then rules and the random controller; with a multimap
    ``regression`` (the policy's own, ``switch`` or ``roger``) also that one."""
    path = str(policy_path)
    out = {
        "teacher": ControllerSpec("teacher", name="teacher"),
        "GMRa": ControllerSpec("policy", policy=path, regression="gmra", name="GMRa"),
        "GMR": ControllerSpec("policy", policy=path, regression="gmr", name="GMR"),
    }
    if regression in OWN_LABELS:
        label = OWN_LABELS[regression]
        out[label] = ControllerSpec("policy", policy=path, regression=regression, name=label)
    return out | {"hand-coded": ControllerSpec("hand-coded", name="hand-coded"),
                  "random": ControllerSpec("random", name="random")}


def start_seed(seed: int, start, j: int) -> int:
    """The seed of trial ``j`` from ``start``: shared by every controller (common random
    numbers: the same random start, sensor noise and world for each of them)."""
    return trial_seed(seed, "random" if start == "random" else f"position-{start}", j)


def trial_specs(ctrl: ControllerSpec, starts, n: int, config: EvalConfig, folder: Path | None,
                experiment: str) -> list[TrialSpec]:
    """``n`` trials of ``ctrl`` from each start (1..10 or "random"), each to the eventual limit."""
    replay = ReplayConfig(max_trial_s=config.eventual_s, payload=config.payload, stall_s=config.stall_s)
    specs = []
    for start in starts:
        for j in range(n):
            name = f"{ctrl.label}-{'r' if start == 'random' else 'p'}{start if start != 'random' else ''}-{j}"
            out = None if folder is None or config.sessions == "none" else str(folder / experiment / f"{name}.mcap")
            specs.append(TrialSpec(ctrl, start, start_seed(config.seed, start, j), replay, out=out,
                                   keep=config.sessions, labels={"experiment": experiment, "start": str(start),
                                                                 "index": j}))
    return specs


def ball_in_box_specs(policy_path, config: EvalConfig, folder: Path | None) -> list[TrialSpec]:
    """Fig. 16 trials: every controller from the ten positions, then random starts."""
    specs = []
    for name, ctrl in controllers(policy_path, config.train.regression).items():
        specs += trial_specs(ctrl, POSITIONS, config.trials_per_position, config, folder, "positions")
        n = config.random_trials if name in ("teacher", "GMRa", "GMR", *OWN_LABELS.values()) \
            else config.baseline_random_trials
        specs += trial_specs(ctrl, ["random"], n, config, folder, "random")
    return specs


def states_specs(policies: dict, config: EvalConfig, folder: Path | None) -> list[TrialSpec]:
    """Model size: each fixed-size GMRa policy from the ten (trained) positions and random
    (untrained) starts."""
    specs = []
    for n, path in policies.items():
        ctrl = ControllerSpec("policy", policy=str(path), regression="gmra", name=f"{n} states")
        specs += trial_specs(ctrl, POSITIONS, config.state_trials_per_position, config, folder, "states")
        specs += trial_specs(ctrl, ["random"], config.state_random_trials, config, folder, "states")
    return specs


def aliasing_index(policy_path, dataset) -> dict:
    """Per starting position: mean over its demonstrations and samples of the distance between
    the GMR and the GMRa outputs on the recorded inputs, in output standard deviations.
    Large where an input is explained by states with different actions (perceptual aliasing:
    GMR averages them, GMRa follows the state sequence)."""
    from ..policy import Policy

    gmra = Policy.load(policy_path)
    gmr = replace(gmra, regression="gmr")
    key, per = group_key(dataset.task), {}
    for d in dataset.demos:
        X = np.array([gmra.inputs_from(**{d.wrench_signal: w}, q=q) for w, q in zip(d.wrench, _q_rows(gmra, d))])
        ys = []
        for p in (gmra, gmr):
            p.reset()
            ys.append(np.array([p.step(x) for x in X]))
        dist = np.linalg.norm((ys[0] - ys[1]) / gmra.output_scale, axis=1).mean()
        per.setdefault(d.labels.get(key), []).append(float(dist))
    return {str(k): round(float(np.mean(v)), 4) for k, v in sorted(per.items(), key=lambda kv: str(kv[0]))}


def _q_rows(policy, demo) -> np.ndarray:
    """(T, 6) joint positions for ``policy.inputs_from``: the demonstration's recorded state
    inputs at the joints the policy reads (its ``q`` sources, in the dataset's state order:
    all six for pouring, the ``joint_inputs`` for ball-in-box), zero elsewhere."""
    joints = [j for s, j in policy.input_sources if s == "q"]
    q = np.zeros((len(demo), 6))
    if joints:
        q[:, joints] = demo.state[:, : len(joints)]
    return q


# --------------------------------------------------------------------------- the whole run


def learn(sessions, task: str, out: Path, config: EvalConfig, policy_name: str, report_name: str, say):
    """Load ``sessions`` for ``task``, train the run's policy (``config.train``) into
    ``out/policy_name`` and its report into ``out/report_name``; returns (dataset, result)."""
    from ..dataset import DatasetConfig, load_sessions
    from ..report import write_report

    ball = task == "ball-in-box"
    dataset = load_sessions(sessions, DatasetConfig(task=task, joint_inputs=config.joint_inputs if ball else (),
                                                    end_at_success=config.end_at_success if ball else None))  # bad input: nothing made yet
    (out / "policies").mkdir(parents=True, exist_ok=True)
    say(f"{task}: training on {len(dataset.demos)} demonstrations ...")
    result = train_policy(dataset, config.train, out / policy_name)
    write_report(result, out / report_name)
    return dataset, result


def evaluate(sessions, out, config: EvalConfig = EvalConfig(), say=print) -> dict:
    """Train on ``sessions`` and run ``config.experiments``; writes into folder ``out``:
    ``policy.json`` (+ ``training/`` report), ``policies/``, ``trials/`` (kept sessions),
    ``results.json``, ``results.md`` and ``results_*.png``.  Returns the results dict."""
    import json
    import time

    t0 = time.perf_counter()
    out = Path(out)
    dataset, main = learn(sessions, "ball-in-box", out, config, "policy.json", "training", say)
    if config.payload is None and set(config.experiments) & {"ball-in-box", "states"}:
        say("identifying the empty container once for all trials ...")
        config = replace(config, payload=str(identify_payload_file(out / "payload.json", "ball-in-box", config.seed)))
    res = {"config": _config_dict(config), "versions": run_versions(), "sessions": dataset.sessions,
           "training": _training_summary(main)}
    specs = []
    if "mifs" in config.experiments:
        say("MIFS-U assessment (three HMMs on held-out demonstrations) ...")
        res["mifs"] = mifs_experiment(dataset, config.train, out / "policies")
    if "ball-in-box" in config.experiments:
        res["aliasing"] = aliasing_index(out / "policy.json", dataset)
        specs += ball_in_box_specs(out / "policy.json", config, out / "trials")
    if "states" in config.experiments:
        say(f"training HMMs of {', '.join(map(str, config.state_counts))} states ...")
        policies = {n: out / "policies" / f"states-{n}.json" for n in config.state_counts}
        for n, path in policies.items():
            # the model-size experiment is the BIC sweep's HMM at each size, whatever --model
            train_policy(dataset, replace(config.train, states=(n,), model="hmm", regression="gmra", hdp=None,
                                          roger=None), path)
        specs += states_specs(policies, config, out / "trials")
    say(f"{len(specs)} trials on {config.n_jobs} worker(s) ...")
    res["trials"] = run_trials_once(specs, config.n_jobs, config.backend, label="trials", address=config.address)
    res["summary"] = score(res["trials"], config.max_trial_s)
    res["targets"] = targets(res, config.max_trial_s)
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    (out / "results.json").write_text(json.dumps(res, indent=1, default=_json_or_str) + "\n")
    write_figures(res, out)
    (out / "results.md").write_text(markdown(res))
    return res


def _json_or_str(o):
    """The results files' JSON: numpy values as :func:`forcelfd.jsonio.json_default`, anything else as text."""
    try:
        return json_default(o)
    except TypeError:
        return str(o)


def versions_line(res: dict) -> str:
    """``Libraries: python 3.11.7, forcelfd 0.1.0, ...`` for a report (empty for older results)."""
    v = res.get("versions") or {}
    return f"Libraries: {', '.join(f'{k} {x}' for k, x in v.items())}." if v else ""


def _config_dict(config: EvalConfig) -> dict:
    from dataclasses import asdict

    d = asdict(config)
    d["train"] = {"mifs": asdict(config.train.mifs), "hmm": asdict(config.train.hmm),
                  "states": list(config.train.states), "regression": config.train.regression, "seed": config.train.seed,
                  "model": config.train.model}
    return d


def _training_summary(result) -> dict:
    bic = result.bic
    return {"selected": result.mifs.selected_names, "zeta": [round(z, 4) for z in result.mifs.zeta],
            "states": bic.states, "bic": [round(float(b), 1) for b in bic.bic], "best_states": bic.best.n_states,
            "demos": len(result.dataset.demos), "samples": result.dataset.n_samples,
            "timings_s": {k: round(v, 2) for k, v in result.timings_s.items()}}


# --------------------------------------------------------------------------- targets


def _volumes_ok(rows) -> int:
    """Pouring trials whose volume was right (``PourTrials.volume_ok``), back upright or not."""
    return sum(bool(PourTrials.volume_ok(r["poured_ml"])) for r in rows)


def _volume_rate(rows) -> float | None:
    return _volumes_ok(rows) / len(rows) if rows else None


def aliased_positions(aliasing: dict) -> list[str]:
    """The starting positions whose aliasing index is at or above the median."""
    vals = np.array(list(aliasing.values()))
    return [k for k, v in aliasing.items() if v >= np.median(vals)] if len(vals) else []


def score(trials: list[dict], strict_s: float) -> dict:
    """The run's summaries (:func:`forcelfd.stats.summarize`, eventual and within ``strict_s``):
    per controller and start for each experiment ("positions", "random", "states") and per
    controller and start set ("sets": the trained positions pooled, the random starts)."""
    out = {exp: summarize([r for r in trials if r["experiment"] == exp], strict_s=strict_s)
           for exp in ("positions", "random", "states")}
    out["sets"] = summarize([r for r in trials if r["experiment"] in ("positions", "random")],
                            keys=("controller", "experiment"), strict_s=strict_s)
    return out


def _limits(strict_s: float | None) -> list[tuple[str, float | None]]:
    """(wording, limit) of each score: the eventual one, then the strict one when given."""
    return [("eventually", None)] + ([] if strict_s is None else [(f"within {strict_s:g} s", strict_s)])


GOAL_RANDOM_TRIALS = 200  # issue 21: >= 95 % over at least 200 random starts
GOAL_P = 0.01  # issue 21: GMRa beats GMR on the aliased positions with p < 0.01


def targets(res: dict, strict_s: float | None = None) -> list[dict]:
    """The issue's targets, measured (name, measured figure, ``n``, ``ci95``, goal, met), each
    success both eventually and within ``strict_s`` (when given): GMRa over random starts and
    from every trained position, GMRa against GMR on the aliased positions (one-sided Fisher
    exact test, ``p_value``; ``n`` and ``n_other`` trials), then the median time to the
    teacher's on the starts both took the ball out from."""
    out = []
    if "aliasing" not in res:
        return out
    rnd, pos = trials_of(res, "random", "GMRa"), trials_of(res, "positions", "GMRa")
    aliased = aliased_positions(res["aliasing"])
    a = [r for r in pos if r["start"] in aliased]
    g = [r for r in trials_of(res, "positions", "GMR") if r["start"] in aliased]
    for when, limit in _limits(strict_s):
        k = successes(rnd, limit)
        out.append({"target": f"GMRa success over random starts, {when}", "measured": rate(rnd, limit), "n": len(rnd),
                    "ci95": interval(k, len(rnd)), "goal": f">= 0.95 over >= {GOAL_RANDOM_TRIALS} trials",
                    "met": bool(rnd and k / len(rnd) >= 0.95 and len(rnd) >= GOAL_RANDOM_TRIALS)})
        per = {s: rate([r for r in pos if r["start"] == s], limit) for s in sorted({r["start"] for r in pos}, key=int)}
        low = [s for s, v in per.items() if v < 0.95]
        k = successes(pos, limit)
        out.append({"target": f"GMRa success from the trained positions, {when}"
                              + (f" (below 0.95: {', '.join(low)})" if low else ""),
                    "measured": rate(pos, limit), "n": len(pos), "ci95": interval(k, len(pos)),
                    "goal": ">= 0.95 from every position", "met": bool(per and not low)})
    for when, limit in _limits(strict_s) if a and g else ():
        sa, sg = successes(a, limit), successes(g, limit)
        p = greater_p_value(sa, len(a), sg, len(g))
        out.append({"target": f"GMRa beats GMR on the aliased positions {', '.join(aliased)}, {when} "
                              f"(GMRa {sa}/{len(a)}, GMR {sg}/{len(g)})",
                    "measured": round(sa / len(a) - sg / len(g), 3), "n": len(a), "n_other": len(g),
                    "p_value": p, "test": "one-sided Fisher exact",
                    "goal": f"success margin > 0 with p < {GOAL_P:g}",
                    "met": bool(sa / len(a) > sg / len(g) and p < GOAL_P)})
    for exp in ("positions", "random"):
        # paired: the same start and seed (common random numbers) taken out by both, so the
        # ratio is not flattered by the policy succeeding only from the easy starts
        teacher = {(r["start"], r["index"]): r for r in trials_of(res, exp, "teacher") if r["success"]}
        pairs = [(r["time_s"], teacher[(r["start"], r["index"])]["time_s"]) for r in trials_of(res, exp, "GMRa")
                 if r["success"] and (r["start"], r["index"]) in teacher]
        ratio = median_ratio(pairs)
        out.append({"target": f"median time to take the ball out, GMRa / teacher on the same {exp} starts "
                              "(paired eventual successes)",
                    "measured": None if ratio is None else round(ratio, 3), "n": len(pairs),
                    "goal": "<= 1.5", "met": bool(ratio is not None and ratio <= 1.5)})
    return out


# --------------------------------------------------------------------------- pages and figures


def shared_trials(trials: list[dict]) -> int:
    """How many of the results are another cell's trial (``same_trial_as``: run once)."""
    return sum("same_trial_as" in t for t in trials)


def trial_rule(cfg: dict) -> str:
    """How an evaluation's ball-in-box trial ends, from its results' ``config``: the eventual
    limit and the stall rule (a results file from before ``stall_s`` had the rule's 5 s)."""
    stall = cfg.get("stall_s", 5.0)
    end = f"or ends as stalled when nothing moved for {stall:g} s" if stall else "with no stall rule"
    return (f"A trial runs until the ball is out or {cfg['eventual_s']:g} s have passed (the paper's scoring: "
            f"the robot keeps trying, retries allowed), {end}")


def markdown(res: dict) -> str:
    tr = res["training"]
    names = list(controllers("policy.json", res["config"]["train"]["regression"]))
    trials, shared = res.get("trials", []), shared_trials(res.get("trials", []))
    ran = (f"; {len(trials) - shared} of {len(trials)} trials ran, the others shared with a cell that runs the "
           "same trial") if shared else ""
    lines = ["# forcelfd evaluate: ball-in-box", "",
             f"Training set: {tr['demos']} demonstrations ({tr['samples']} samples at 50 Hz). "
             f"MIFS-U selected **{', '.join(tr['selected'])}**; BIC chose **{tr['best_states']} states** "
             f"from {tr['states'][0]}-{tr['states'][-1]}. Run time {res['wall_s']:.0f} s{ran}.", ""]
    lines += [line, ""] if (line := versions_line(res)) else []
    if "mifs" in res:
        lines += ["## Fig. 12: joint-trajectory RMSE (degrees) on held-out demonstrations", "",
                  f"Held out: one demonstration per initial position ({len(res['mifs']['held_out'])}); "
                  f"trained on {res['mifs']['n_train']}.", "", mifs_table(res["mifs"]), "",
                  "![RMSE](results_mifs.png)", ""]
    if res["summary"].get("positions"):
        cfg = res["config"]
        strict = f"within {cfg['max_trial_s']:g} s"
        lines += ["## Fig. 16: success and time to take the ball out", "",
                  trial_rule(cfg) + "; the strict score counts the successes of the same "
                  f"trials {strict}. Time: from the trial's start to the ball leaving the box, of the eventual "
                  "successes.", "", scores_table(res["summary"]["sets"], names), "",
                  f"Per start; each cell: success eventually / {strict}, mean ± std time of the eventual "
                  "successes.", "",
                  positions_table(res["summary"]["positions"] + res["summary"]["random"], names), "",
                  "![times](results_positions.png)", "",
                  "## Perceptual aliasing (GMR vs GMRa on the training demonstrations)", "",
                  markdown_table(["position", "aliasing index"], list(res["aliasing"].items())), "",
                  f"Aliased positions (index at or above the median): {', '.join(aliased_positions(res['aliasing']))}.", ""]
    if res["summary"].get("states"):
        lines += ["## Model size", "", states_table(res), "", "![states](results_states.png)", ""]
    if res["targets"]:
        lines += ["## Targets", "", targets_table(res["targets"]), ""]
    return "\n".join(lines)


def write_figures(res: dict, out: Path) -> list[Path]:
    """``results_mifs.png`` (Fig. 12), ``results_positions.png`` (Fig. 16: success, top, and
    mean ± std time, bottom, per start and controller) and ``results_states.png`` (model
    size), those the run has results for."""
    paths = []
    if "mifs" in res:
        paths.append(out / "results_mifs.png")
        with figure(paths[-1], (7, 3.6)) as ax:
            plot_rmse_per_joint(ax, res["mifs"])
    if res["summary"].get("positions"):
        summary, names = res["summary"]["positions"] + res["summary"]["random"], list(controllers("policy.json", res["config"]["train"]["regression"]))
        starts = [str(p) for p in POSITIONS] + ["random"]
        paths.append(out / "results_positions.png")
        with figure(paths[-1], (10, 5.5), 2, 1, sharex=True) as (top, bottom):
            plot_success_by_start(top, summary, names, starts)
            plot_time_by_start(bottom, summary, names, starts, ylabel="time to take the ball out (s)")
    if res["summary"].get("states"):
        paths.append(out / "results_states.png")
        with figure(paths[-1], (5.5, 3.6)) as ax:
            plot_success_by_states(ax, res)
    return paths


# --------------------------------------------------------------------------- the training set


def split(items: list, parts: int) -> list[list]:
    """``items`` in up to ``parts`` consecutive, nearly equal, non-empty chunks."""
    edges = np.linspace(0, len(items), min(parts, len(items)) + 1).round().astype(int)
    return [items[a:b] for a, b in zip(edges[:-1], edges[1:]) if b > a]


def record_training_set(folder, n_demos: int = 40, seed: int = 0, n_jobs: int = 2, positions=POSITIONS,
                        max_demo_s: float = 20.0) -> tuple[list[Path], list[dict]]:
    """Record ``n_demos`` ball-in-box demonstrations with the scripted teacher in the teleop
    loop (:class:`forcelfd.replay.ReplaySession` with the teacher acting, tail 0.2 s as
    ``forcelfd teleop``), split over ``n_jobs`` session files recorded in parallel.
    Returns the files and every demonstration's result (labels, success, time)."""
    import joblib

    starts = demo_schedule(n_demos, positions)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    seeds = [trial_seed(seed, "teach", i) for i in range(n_demos)]
    chunks = split(list(zip(starts, seeds)), n_jobs)
    jobs = [(folder / f"ball-in-box-part{k}.mcap", chunk, max_demo_s) for k, chunk in enumerate(chunks)]
    parts = joblib.Parallel(n_jobs=len(jobs))(joblib.delayed(_record_part)(*j) for j in jobs)
    return [p for p, _ in parts], [r | {"start": str(r["initial_position"])} for _, rs in parts for r in rs]


def _record_part(path: Path, chunk: list, max_demo_s: float) -> tuple[Path, list[dict]]:
    path.unlink(missing_ok=True)
    starts, seeds = zip(*chunk)
    config = ReplayConfig(max_trial_s=max_demo_s, tail_s=0.2)
    with ReplaySession(ControllerSpec("teacher", name="teacher"), config, seed=seeds[0], out=path) as session:
        results = session.trials(starts, seeds)
    return path, results


# --------------------------------------------------------------------------- pouring (Figs. 17, 18)


def record_pouring_set(folder, bottles: int = 3, seed: int = 0, n_jobs: int = 2,
                       strategy=None) -> tuple[list[Path], list[dict]]:
    """The paper's pouring training set: ``bottles`` full bottles of four 100 ml drinks each,
    poured by the scripted teacher in the teleop loop (``forcelfd teleop --task pouring``'s
    session), one session file per bottle, recorded in parallel.  ``strategy``: the teacher's
    ``PouringStrategy`` (None: its defaults)."""
    import joblib

    if bottles < 1:
        raise ConfigError(f"the pouring set needs at least one bottle, got {bottles}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [(folder / f"pouring-bottle{b + 1}.mcap", trial_seed(seed, "bottle", b), strategy) for b in range(bottles)]
    parts = joblib.Parallel(n_jobs=min(n_jobs, bottles))(joblib.delayed(_pour_bottle)(*j) for j in jobs)
    return [p for p, _ in parts], [r for _, rs in parts for r in rs]


def _pour_bottle(path: Path, seed: int, strategy=None) -> tuple[Path, list[dict]]:
    path.unlink(missing_ok=True)
    with TeachSession(TeachConfig(task="pouring", seed=seed), out=path) as session:
        if strategy is not None:
            session.runner.teacher.strategy = strategy
        session.record(PouringRunner.drinks_per_bottle)
    return path, session.results


def pouring_levels(dataset) -> dict[int, float]:
    """Mean starting fill (ml) of the demonstrations at each trained level (drinks already poured)."""
    fills: dict[int, list] = {}
    for d in dataset.demos:
        fills.setdefault(int(d.labels["fill_level"]), []).append(float(d.labels["fill_ml"]))
    return {k: round(float(np.mean(v)), 1) for k, v in sorted(fills.items())}


def pouring_starts(levels: dict[int, float]) -> dict[str, list[float]]:
    """Fill levels to pour from: the trained ones, the midpoints between them
    (interpolation) and half a drink and a drink below the lowest (extrapolation)."""
    trained = sorted(levels.values(), reverse=True)
    mid = [round((a + b) / 2, 1) for a, b in zip(trained[:-1], trained[1:])]
    low = [round(trained[-1] - 50.0 * k, 1) for k in (1, 2) if trained[-1] - 50.0 * k > 0]
    return {"trained": trained, "interpolated": mid, "extrapolated": low}


def pouring_specs(policy_path, starts: dict, trials: int, config: EvalConfig, folder: Path | None) -> list[TrialSpec]:
    """``trials`` drinks of the GMRa policy from each fill level of ``starts`` and, for each, the
    scripted teacher's drink from the same fill level and seed (the same bottle packing and
    sensor noise: its reference, :func:`compare_to_teacher`); with a multimap model
    (``config.train.regression`` ``switch`` or ``roger``) also its own regression's drinks,
    the same bottles, labelled as :data:`OWN_LABELS` names it."""
    path = str(policy_path)
    own = config.train.regression
    ctrls = (ControllerSpec("policy", policy=path, regression="gmra", name="GMRa"),
             *((ControllerSpec("policy", policy=path, regression=own, name=OWN_LABELS[own]),) if own in OWN_LABELS else ()),
             ControllerSpec("teacher", name="teacher"))
    replay = ReplayConfig(task="pouring", max_trial_s=config.pouring_max_trial_s, payload=config.pouring_payload,
                          stall_s=config.pouring_stall_s)
    specs = []
    for ctrl in ctrls:
        for kind, fills in starts.items():
            for fill in fills:
                for j in range(trials):
                    out = None if folder is None or config.sessions == "none" else \
                        str(folder / "pouring" / f"{ctrl.label}-{kind}-{fill:g}ml-{j}.mcap")
                    specs.append(TrialSpec(ctrl, fill, trial_seed(config.seed, f"pour-{fill:g}", j), replay, out=out,
                                           keep=config.sessions,
                                           labels={"experiment": "pouring", "condition": kind, "start": f"{fill:g}",
                                                   "index": j}))
    return specs


TILT_EVERY = 20  # cycles between kept tilt samples: 50 Hz, the policy's rate


def run_pour_trial(spec: TrialSpec) -> dict:
    """:func:`forcelfd.app.replay.run_trial` of one drink, with the tilt joint's measured
    trajectory ``q6_rad`` (rad, every ``TILT_EVERY`` cycles from the drink's start, ``q6_dt_s``
    apart) read back from the drink's session, which is then kept or removed as ``spec.keep``
    says (recorded to a scratch folder when ``spec.out`` is None)."""
    import tempfile

    from ..session import SessionReader

    with tempfile.TemporaryDirectory(prefix="forcelfd-drink-") as tmp:
        path = Path(spec.out) if spec.out is not None else Path(tmp) / "drink.mcap"
        result = run_trial(replace(spec, out=str(path), keep="all"))
        demo = SessionReader(path).demos[0]
        if spec.out is None or (spec.keep == "failures" and result["success"]):
            path.unlink(missing_ok=True)
            result["session"] = None
    q6, t_ns = demo.array("q")[::TILT_EVERY, 5], demo.records["t_ns"][::TILT_EVERY]
    dt_s = float(np.median(np.diff(t_ns))) * 1e-9 if len(t_ns) > 1 else TILT_EVERY * 1e-3
    return result | {"q6_rad": np.round(q6, 5).tolist(), "q6_dt_s": round(dt_s, 6)}


def _drink_key(r: dict) -> tuple:
    return r["condition"], r["start"], r["index"]


def tilt(r: dict) -> np.ndarray:
    """A drink's tilt q6(t) - q6(0) (rad, every ``q6_dt_s`` from its start)."""
    q = np.asarray(r["q6_rad"], dtype=float)
    return q - q[0]


def compare_to_teacher(trials: list[dict], teacher: list[dict]) -> None:
    """Each drink (of ``trials`` and ``teacher``) gains ``max_tilt_rad``; each policy drink
    with a teacher's drink of the same condition, fill level and index gains
    ``tilt_rmse_rad`` (:func:`forcelfd.stats.trajectory_rmse` of the two tilts, aligned at the
    drink's start over their common duration), ``teacher_max_tilt_rad``,
    ``teacher_poured_ml`` and ``teacher_duration_s``.  In place."""
    for r in trials + teacher:
        r["max_tilt_rad"] = round(float(tilt(r).max()), 4)
    ref = {_drink_key(r): r for r in teacher}
    for r in trials:
        t = ref.get(_drink_key(r))
        if t is not None:
            r |= {"tilt_rmse_rad": round(trajectory_rmse(tilt(r), tilt(t)), 4),
                  "teacher_max_tilt_rad": t["max_tilt_rad"], "teacher_poured_ml": t["poured_ml"], "teacher_duration_s": t["duration_s"]}


def _mean_sd(rows: list[dict], key: str) -> tuple[float | None, float | None]:
    """(mean, sample sd) of ``key`` over the ``rows`` that have it; None where there are too few."""
    v = np.array([r[key] for r in rows if r.get(key) is not None], dtype=float)
    return (float(v.mean()) if len(v) else None), (float(v.std(ddof=1)) if len(v) > 1 else None)


def pouring_summary(trials: list[dict]) -> list[dict]:
    """Per condition and fill level: drinks, poured ml (mean, std, each), share within
    100 +/- 15 ml (``within``, the volume alone), share returned to the start pose
    (``returned``), share of both (``success``), and where the drinks were compared with the
    teacher's (:func:`compare_to_teacher`) the means of ``tilt_rmse_rad``, ``max_tilt_rad``,
    ``teacher_max_tilt_rad`` and ``teacher_poured_ml`` (None otherwise)."""
    groups: dict[tuple, list] = {}
    for r in trials:
        groups.setdefault((r["condition"], r["start"]), []).append(r)
    rows = []
    for (cond, start), rs in groups.items():
        ml = np.array([r["poured_ml"] for r in rs], dtype=float)
        rows.append({"condition": cond, "start_ml": float(start), "fill_ml": float(np.mean([r["fill_ml"] for r in rs])),
                     "n": len(rs), "poured_ml": ml.round(1).tolist(), "mean_ml": float(ml.mean()),
                     "std_ml": float(ml.std(ddof=1)) if len(ml) > 1 else None,
                     "within": _volume_rate(rs),
                     "returned": sum(bool(r.get("returned")) for r in rs) / len(rs),
                     "success": sum(bool(r["success"]) for r in rs) / len(rs),
                     "outcomes": {o: sum(r["outcome"] == o for r in rs) for o in sorted({r["outcome"] for r in rs})}}
                    | {k: _mean_sd(rs, k)[0] for k in ("tilt_rmse_rad", "max_tilt_rad", "teacher_max_tilt_rad",
                                                       "teacher_poured_ml")})
    return rows


def pouring_conditions(trials: list[dict], teacher: list[dict]) -> list[dict]:
    """Per condition (in :data:`POUR_CONDITIONS` order): drinks ``n``, poured volume mean and sd,
    drinks within 100 +/- 15 ml (``k``, ``within``, exact 95 % interval ``ci95``), the tilt
    RMSE against the teacher's drink (mean, sd; rad), the mean maximum tilt of the policy's and
    of the teacher's drinks, and the teacher's drinks within 100 +/- 15 ml (``teacher_k`` of
    ``teacher_n``)."""
    rows = []
    for cond in POUR_CONDITIONS:
        rs, ts = [r for r in trials if r["condition"] == cond], [r for r in teacher if r["condition"] == cond]
        if not rs:
            continue
        k = _volumes_ok(rs)
        ml, rmse = _mean_sd(rs, "poured_ml"), _mean_sd(rs, "tilt_rmse_rad")
        rows.append({"condition": cond, "n": len(rs), "mean_ml": ml[0], "std_ml": ml[1], "k": k, "within": k / len(rs),
                     "ci95": interval(k, len(rs)), "tilt_rmse_rad": rmse[0], "tilt_rmse_sd_rad": rmse[1],
                     "max_tilt_rad": _mean_sd(rs, "max_tilt_rad")[0],
                     "teacher_max_tilt_rad": _mean_sd(ts, "max_tilt_rad")[0],
                     "teacher_k": _volumes_ok(ts), "teacher_n": len(ts)})
    return rows


def pouring_targets(trials: list[dict]) -> list[dict]:
    """The issue's pouring target: the poured volume within 100 +/- 15 ml in at least 90 % of at
    least 64 drinks at interpolated levels (when the run poured from them); then at trained and
    interpolated levels, the volume alone and with the bottle also back at the start pose (a
    trial's ``success``, the stricter reading); and as an observation without a target
    (``met`` None) the extrapolated levels, which the paper reports failing."""
    out = []
    cases = ([(("interpolated",), False, 64)] if any(r["condition"] == "interpolated" for r in trials) else []) + [
        (("trained", "interpolated"), False, 0), (("trained", "interpolated"), True, 0), (("extrapolated",), True, 0)]
    for conds, back, n_min in cases:
        rs = [r for r in trials if r["condition"] in conds]
        k = successes(rs) if back else _volumes_ok(rs)
        rate = k / len(rs) if rs else None
        target = conds != ("extrapolated",)
        what = "pours within 100 +/- 15 ml" + (" and back at the start pose" if back else "")
        goal = ">= 0.9" + (f" over >= {n_min} drinks" if n_min else "")
        out.append({"target": f"{what}, {' and '.join(conds)} fill levels", "measured": rate,
                    "n": len(rs), "ci95": interval(k, len(rs)),
                    "goal": goal if target else "none (the paper: extrapolation fails)",
                    "met": bool(rate is not None and rate >= 0.9 and len(rs) >= n_min) if target else None})
    return out


def own_pouring(label: str, drinks: list[dict], gmra: list[dict], teacher: list[dict]) -> dict:
    """The multimap model's own drinks (controller ``label``) beside the teacher's and paired
    with GMRa's on the same bottles: ``trials``, ``summary``, ``conditions`` as for GMRa, and
    ``paired`` (:func:`forcelfd.stats.mcnemar_exact` of GMRa's successes against its own, a
    drink a success when within 100 +/- 15 ml and back at the start pose)."""
    own = [r for r in drinks if r["controller"] == label]
    compare_to_teacher(own, teacher)
    mine = {_drink_key(r): bool(r["success"]) for r in own}
    pairs = [(bool(r["success"]), mine[_drink_key(r)]) for r in gmra if _drink_key(r) in mine]
    return {"controller": label, "trials": own, "summary": pouring_summary(own),
            "conditions": pouring_conditions(own, teacher), "success": _rate_row(successes(own), len(own)),
            "paired": mcnemar_exact([a for a, _ in pairs], [b for _, b in pairs]) | {"n": len(pairs)}}


def _rate_row(k: int, n: int) -> dict:
    return {"k": k, "n": n, "rate": k / n if n else None, "ci95": interval(k, n)}


def evaluate_pouring(sessions, out, config: EvalConfig = EvalConfig(), say=print) -> dict:
    """Figs. 17, 18 (and Fig. 12 b with "mifs"): train a pouring policy on ``sessions`` and
    pour from trained, interpolated and extrapolated fill levels, each drink beside the
    teacher's from the same fill and bottle (``teacher_trials``); writes
    ``results_pouring.{json,md,png}``, ``results_pouring_tilt.png`` and ``pouring_policy.json``
    into ``out``."""
    import json
    import time

    t0 = time.perf_counter()
    out = Path(out)
    dataset, main = learn(sessions, "pouring", out, config, "pouring_policy.json", "pouring_training", say)
    if config.pouring_payload is None:
        say("pouring: identifying the empty bottle once for all drinks ...")
        config = replace(config, pouring_payload=str(identify_payload_file(out / "payload_pouring.json", "pouring",
                                                                          config.seed)))
    res = {"config": _config_dict(config), "versions": run_versions(), "sessions": dataset.sessions,
           "training": _training_summary(main), "levels": pouring_levels(dataset)}
    if "mifs" in config.experiments:
        say("pouring: MIFS-U assessment ...")
        res["mifs"] = mifs_experiment(dataset, config.train, out / "policies", prefix="pouring-")
    res["starts"] = {k: v for k, v in pouring_starts(res["levels"]).items() if k in config.pouring_conditions}
    specs = pouring_specs(out / "pouring_policy.json", res["starts"], config.pouring_trials, config, out / "trials")
    say(f"pouring: {len(specs)} drinks (the policy's and the teacher's) on {config.n_jobs} worker(s) ...")
    drinks = run_parallel(run_pour_trial, specs, config.n_jobs, config.backend, label="drinks",
                          address=config.address)
    res["trials"] = [r for r in drinks if r["controller"] == "GMRa"]
    res["teacher_trials"] = [r for r in drinks if r["controller"] == "teacher"]
    compare_to_teacher(res["trials"], res["teacher_trials"])
    res["summary"] = pouring_summary(res["trials"])
    res["conditions"] = pouring_conditions(res["trials"], res["teacher_trials"])
    res["targets"] = pouring_targets(res["trials"])
    if config.train.regression in OWN_LABELS:
        res["own"] = own_pouring(OWN_LABELS[config.train.regression], drinks, res["trials"], res["teacher_trials"])
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    (out / "results_pouring.json").write_text(json.dumps(res, indent=1, default=_json_or_str) + "\n")
    with figure(out / "results_pouring.png", (6, 3.8)) as ax:
        plot_poured_volumes(ax, res["trials"], POUR_CONDITIONS)
    write_tilt_figure(res, out / "results_pouring_tilt.png")
    if "mifs" in res:
        with figure(out / "results_pouring_mifs.png", (7, 3.6)) as ax:
            plot_rmse_per_joint(ax, res["mifs"])
    (out / "results_pouring.md").write_text(pouring_markdown(res))
    return res


def write_tilt_figure(res: dict, path: Path) -> Path:
    """The tilt q6(t) of every drink against the teacher's from the same fill, one panel per
    condition of the run (:func:`forcelfd.figures.plot_tilt_trajectories`)."""
    ref = {_drink_key(r): r for r in res["teacher_trials"]}
    conds = [c for c in POUR_CONDITIONS if any(r["condition"] == c for r in res["trials"])] or ["trained"]
    with figure(path, (4.2 * len(conds), 3.6), 1, len(conds), sharey=True, squeeze=False) as axes:
        for ax, cond in zip(axes[0], conds):
            pairs = [(r, ref[_drink_key(r)]) for r in res["trials"] if r["condition"] == cond and _drink_key(r) in ref]
            plot_tilt_trajectories(ax, pairs, f"{cond} fill levels")
    return path


def pouring_table(rows: list[dict]) -> str:
    def num(v, digits):
        return "-" if v is None else f"{v:.{digits}f}"

    body = [[r["condition"], f"{r['fill_ml']:.0f}", r["n"], ", ".join(f"{v:.0f}" for v in r["poured_ml"]),
             mean_sd(r["mean_ml"], r["std_ml"], digits=1), pct(r["within"]), pct(r["returned"]), pct(r["success"]),
             num(r.get("teacher_poured_ml"), 0), num(r.get("tilt_rmse_rad"), 3),
             f"{num(r.get('max_tilt_rad'), 2)} / {num(r.get('teacher_max_tilt_rad'), 2)}",
             ", ".join(f"{k} {v}" for k, v in r["outcomes"].items())]
            for r in sorted(rows, key=lambda r: -r["fill_ml"])]
    return markdown_table(["fill levels", "fill at start (ml)", "drinks", "poured (ml)", "mean ± std (ml)",
                           "within 100 ± 15 ml", "back at start pose", "both", "teacher poured (ml)",
                           "tilt RMSE (rad)", "max tilt policy / teacher (rad)", "outcomes"], body)


def pouring_conditions_table(rows: list[dict]) -> str:
    """One row per condition (:func:`pouring_conditions`)."""
    def rad(v):
        return "-" if v is None else f"{v:.3f}"

    body = [[r["condition"], r["n"], mean_sd(r["mean_ml"], r["std_ml"], digits=1), rate_cell(r["k"], r["n"], r["ci95"]),
             mean_sd(r["tilt_rmse_rad"], r["tilt_rmse_sd_rad"], digits=3), f"{rad(r['max_tilt_rad'])} / "
             f"{rad(r['teacher_max_tilt_rad'])}", f"{r['teacher_k']}/{r['teacher_n']}"] for r in rows]
    return markdown_table(["fill levels", "drinks", "poured, mean ± sd (ml)", "within 100 ± 15 ml (95 % interval)",
                           "tilt RMSE against the teacher, mean ± sd (rad)", "max tilt, policy / teacher (rad)",
                           "teacher within 100 ± 15 ml"], body)


def pouring_markdown(res: dict) -> str:
    tr = res["training"]
    lines = ["# forcelfd evaluate: pouring", "",
             f"Training set: {tr['demos']} drinks ({tr['samples']} samples at 50 Hz) from fill levels "
             + ", ".join(f"{v:.0f} ml" for v in res["levels"].values())
             + f". MIFS-U selected **{', '.join(tr['selected'])}** (plus the joint positions q); "
             f"BIC chose **{tr['best_states']} states**. Run time {res['wall_s']:.0f} s.", ""]
    lines += [line, ""] if (line := versions_line(res)) else []
    if "mifs" in res:
        lines += ["## Fig. 12 b: joint-trajectory RMSE (degrees) on held-out drinks", "", mifs_table(res["mifs"]),
                  "", "![RMSE](results_pouring_mifs.png)", ""]
    lines += ["## Figs. 17, 18: the tilt against the teacher's, and the poured volume", "",
              "Each policy drink beside the scripted teacher's from the same fill level and bottle (the same "
              "trial seed: the same packing and sensor noise). Tilt: the measured q6(t) - q6(0), sampled at "
              "50 Hz; its RMSE is taken with both drinks aligned at their start, over their common duration "
              "(no time warping: the paper compares the joint trajectories in time, Fig. 18, and a slower "
              "tilt pours differently). The paper found interpolation working and extrapolation failing.", "",
              pouring_conditions_table(res["conditions"]), "", "![tilt](results_pouring_tilt.png)", "",
              "Per fill level:", "", pouring_table(res["summary"]), "",
              "![poured](results_pouring.png)", "", "## Targets", "", targets_table(res["targets"]), ""]
    if "own" in res:
        o, pr = res["own"], res["own"]["paired"]
        lines += [f"## The model's own regression: {o['controller']}", "",
                  f"The same bottles as GMRa's. Within 100 ± 15 ml and back at the start pose: "
                  f"{rate_cell(o['success']['k'], o['success']['n'], o['success']['ci95'])}; against GMRa, "
                  f"{pr['only_a']} drinks only GMRa poured right and {pr['only_b']} only {o['controller']} "
                  f"(exact McNemar, two-sided p = {pr['p_two_sided']:.2g}, {pr['n']} pairs).", "",
                  pouring_conditions_table(o["conditions"]), "", "Per fill level:", "", pouring_table(o["summary"]), ""]
    return "\n".join(lines)
