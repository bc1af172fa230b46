"""``forcelfd train``: sessions -> MIFS-U inputs -> HMM chosen by BIC -> GMRa policy file and report.

    forcelfd train sessions/ --task ball-in-box --out policy.json
    forcelfd train a.mcap b.mcap --task pouring --k 3 --states 3-8 --out pour.json --report pour_report

The pipeline (:func:`train`) is also what ``forcelfd bench learn`` times.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import ConfigError
from ..gmr import valid_transition_floor

HELP = "learn: select inputs (MIFS-U), fit an HMM (BIC), write a GMRa policy"


def _default_mifs():
    from ..mifs import MIFSConfig

    return MIFSConfig(phi=0.3)


def _default_hmm():
    from ..hmm import HMMConfig

    return HMMConfig(n_jobs=2)


# GMRa's transition floor: 0, the HMM as fitted (docs/learning.md, "Ball-in-box: GMRa's forward
# variable in closed loop": a floor of 0.01 was measured and did not help)
TRANSITION_FLOOR = 0.0


@dataclass(frozen=True)
class TrainSettings:
    """What ``train`` does: ``mifs`` (:class:`forcelfd.mifs.MIFSConfig`, default phi = 0.3),
    ``hmm`` (:class:`forcelfd.hmm.HMMConfig`), ``states`` for the BIC sweep, ``regression``
    (``gmra`` or ``gmr``) in the policy, and the ``seed``. ``joint_scale_rad``: the smallest
    scale by which a joint-position input is standardised (rad; 0: its own spread alone), so
    that a joint the teacher never moved, whose demonstrations differ by servo sag and drift of
    a milliradian, is not stretched to unit variance (``docs/learning.md``). ``clamp_outputs``
    (pouring): the policy clips its joint targets to the range the teacher commanded
    (:attr:`forcelfd.policy.Policy.output_range`). ``transition_floor``: written into the
    policy; GMRa's filter then runs on ``(1 - eps) A + eps / N`` (:class:`forcelfd.gmr.GMRa`;
    0: the HMM's transitions as fitted). ``parametric`` (pouring): the ``@start`` inputs are
    parameters of a parametric HMM (:mod:`forcelfd.hmm`) rather than emitted by its states."""

    mifs: object = field(default_factory=_default_mifs)
    hmm: object = field(default_factory=_default_hmm)
    states: tuple = tuple(range(2, 11))
    regression: str = "gmra"
    seed: int = 0
    joint_scale_rad: float = 0.1
    clamp_outputs: bool = True
    transition_floor: float = TRANSITION_FLOOR
    parametric: bool = False

    def __post_init__(self):
        if self.regression not in ("gmra", "gmr"):
            raise ConfigError(f"regression must be gmra or gmr, got {self.regression!r}")
        if not (isinstance(self.joint_scale_rad, (int, float)) and 0 <= self.joint_scale_rad < np.inf):
            raise ConfigError(f"joint_scale_rad must be a finite number >= 0, got {self.joint_scale_rad!r}")
        if not valid_transition_floor(self.transition_floor):
            raise ConfigError(f"transition_floor must be in [0, 1), got {self.transition_floor!r}")
        if not self.states or min(self.states) < 1:
            raise ConfigError(f"states must be positive counts, got {self.states!r}")


@dataclass
class TrainResult:
    """The policy plus everything the report shows. ``timings_s``: seconds per stage."""

    policy: object
    mifs: object
    bic: object
    dataset: object
    joint: np.ndarray
    fit_rmse: dict = field(default_factory=dict)
    timings_s: dict = field(default_factory=dict)


def train(dataset, settings: TrainSettings = TrainSettings(), progress=None) -> TrainResult:
    """Train a policy on ``dataset`` (:class:`forcelfd.dataset.Dataset`).

    ``progress(stage, done, total)`` is called as stages and EM runs finish.
    """
    from ..dataset import Scaler
    from ..hmm import select_by_bic
    from ..mifs import select_inputs

    say = progress or (lambda *a: None)
    t0 = time.perf_counter()
    Y = dataset.targets()  # what the model learns (pouring: increments over q(t))
    mifs = select_inputs(dataset.candidates(), Y, settings.mifs,
                         dataset.candidate_names, dataset.target_names)
    t1 = time.perf_counter()
    say("mifs", 1, 1)
    X, _ = dataset.inputs(mifs.selected)
    joint = np.hstack([X, Y])
    n_wrench, n_state = X.shape[1] - len(dataset.state_names), len(dataset.state_names)  # wrench (and @start)
    min_scale = np.r_[np.zeros(n_wrench), np.full(n_state, settings.joint_scale_rad), np.zeros(Y.shape[1])]
    scaler = Scaler.fit(joint, min_scale)
    Z = scaler.transform(joint)
    hmm = settings.hmm
    if settings.parametric:
        if not dataset.start_inputs:
            raise ConfigError("a parametric HMM needs @start inputs (pouring's --start-inputs) as its parameters")
        n_sel = len(mifs.selected)
        hmm = dataclasses.replace(hmm, parameters=tuple(range(n_sel, n_sel + len(dataset.start_inputs))))
    bic = select_by_bic(Z, dataset.lengths, settings.states, hmm, settings.seed,
                        progress=lambda done, total, n: say("hmm", done, total))
    t2 = time.perf_counter()
    policy = make_policy(dataset, settings, mifs, scaler, bic, Z)
    say("replay", 0, 1)
    fit_rmse = reproduction_rmse(policy, dataset, mifs.selected)
    say("replay", 1, 1)
    policy.training["fit_rmse"] = fit_rmse
    t3 = time.perf_counter()
    # timings stay out of the policy file: the same sessions and seed give the same bytes
    timings = {"mifs": t1 - t0, "hmm_bic": t2 - t1, "policy": t3 - t2, "total": t3 - t0}
    return TrainResult(policy, mifs, bic, dataset, joint, fit_rmse, timings)


def make_policy(dataset, settings: TrainSettings, mifs, scaler, bic, Z):
    """The policy of the BIC-chosen HMM; ``Z`` the standardised joint training data."""
    from ..policy import Policy, library_versions

    best = bic.best
    # GMR's priors: how much of the data each state explains
    occupancy = best.model.predict_proba(Z, dataset.lengths).mean(axis=0)
    wrench = [[dataset.wrench_signal, int(i)] for i in mifs.selected]
    start = [[f"{dataset.wrench_signal}@start", int(i)] for i in dataset.start_inputs]
    sources = wrench + start + [["q", int(name[1:]) - 1] for name in dataset.state_names]  # "q5" -> joint index 4
    _, in_names = dataset.inputs(mifs.selected)
    dx = len(in_names)
    params = best.params()
    # a relative target is learned over the state inputs, which come last
    n_state = len(dataset.state_names)
    offset = [dx - n_state + j for j in range(len(dataset.output_names))] if dataset.relative else None
    return Policy(
        dataset.task, settings.regression, dataset.rate_hz, in_names, sources, list(dataset.output_names),
        "dq_cmd" if dataset.task == "ball-in-box" else "q_cmd(t+1)",
        scaler.mean[:dx], scaler.scale[:dx], scaler.mean[dx:], scaler.scale[dx:],
        params["startprob"], params["transmat"], params["means"], params["covars"], occupancy / occupancy.sum(),
        features=mifs.to_dict(),
        training={"settings": _settings_dict(settings), "dataset": dataset.settings, "bic": bic.to_dict(),
                  "n_demos": len(dataset.demos), "n_samples": dataset.n_samples, "skipped": dataset.skipped},
        sessions=[{"file": s["path"].rsplit("/", 1)[-1], "sha256": s["sha256"], "demos": s["demos"]}
                  for s in dataset.sessions],
        versions=library_versions(), output_offset=offset,
        output_range=_output_range(dataset) if settings.clamp_outputs and dataset.task == "pouring" else None,
        transition_floor=settings.transition_floor,
    )


def _output_range(dataset) -> list:
    """[low, high] per output: the joint targets the teacher commanded (pouring)."""
    Y = dataset.outputs()
    return [Y.min(axis=0).tolist(), Y.max(axis=0).tolist()]


def reproduction_rmse(policy, dataset, selected) -> dict:
    """RMSE per output of the policy replayed on every training demonstration (inputs from the
    recording, one reset per demonstration), with GMRa and with GMR on the same states."""

    out = {}
    for reg in ("gmra", "gmr"):
        p = policy if policy.regression == reg else dataclasses.replace(policy, regression=reg)
        err = []
        for d in dataset.demos:
            X = dataset.demo_inputs(d, selected)
            p.reset()
            err.append(np.array([p.step(x) for x in X]) - d.outputs)
        e = np.vstack(err)
        out[reg] = dict(zip(dataset.output_names, np.sqrt((e ** 2).mean(axis=0)).round(6).tolist()))
    return out


def _settings_dict(s: TrainSettings) -> dict:
    return {"mifs": asdict(s.mifs), "hmm": asdict(s.hmm), "states": list(s.states),
            "regression": s.regression, "seed": s.seed, "joint_scale_rad": s.joint_scale_rad,
            "clamp_outputs": s.clamp_outputs, "transition_floor": s.transition_floor, "parametric": s.parametric}


# --------------------------------------------------------------------------- CLI


def parse_states(text: str) -> tuple:
    """``"2-10"``, ``"3,5,7"`` or ``"5"`` -> a sorted tuple of state counts."""
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-", 1))
            out = tuple(range(lo, hi + 1))
        else:
            out = tuple(sorted({int(v) for v in text.split(",")}))
    except ValueError:
        raise ConfigError(f"--states takes a range like 2-10 or a list like 3,5,7; got {text!r}") from None
    if not out or out[0] < 1:
        raise ConfigError(f"--states must name positive state counts, got {text!r}")
    return out


def add_arguments(p) -> None:
    p.add_argument("sessions", nargs="+", metavar="SESSION", help="session files (.mcap) or folders of them")
    p.add_argument("--task", default="ball-in-box", choices=["ball-in-box", "pouring"], help="task to learn")
    p.add_argument("--out", default="policy.json", help="policy file to write (default policy.json)")
    sel = p.add_mutually_exclusive_group()
    sel.add_argument("--k", type=int, help="keep exactly K inputs (MIFS-U)")
    sel.add_argument("--phi", type=float, help="keep inputs while zeta >= PHI (default 0.3 when --k is not given)")
    p.add_argument("--states", default="2-10", help="HMM state counts for the BIC sweep (default 2-10)")
    p.add_argument("--regression", default="gmra", choices=["gmra", "gmr"], help="regression in the policy")
    p.add_argument("--rate-hz", type=float, default=50.0, help="learning and policy tick rate (default 50)")
    p.add_argument("--wrench-frame", default=None, choices=["base", "sensor"],
                   help="axes of the wrench inputs (default: the dataset's, see docs/learning.md)")
    p.add_argument("--velocity-target", default=None, choices=["tick-mean", "instant"],
                   help="ball-in-box velocity targets (default: the dataset's, see docs/learning.md)")
    p.add_argument("--restarts", type=int, default=2, help="EM restarts per state count (default 2)")
    p.add_argument("--jobs", type=int, default=2, help="parallel EM runs (default 2)")
    p.add_argument("--covar-floor", type=float, default=1e-3, help="smallest state variance, standardised units")
    p.add_argument("--floor-mode", default="clip", choices=["clip", "prior"],
                   help="how the floor acts: eigenvalues clipped after each M-step (default) or an inverse-Wishart prior")
    add_joint_scale_argument(p)
    add_joint_inputs_argument(p)
    p.add_argument("--start-inputs", default="Fz",
                   help="pouring: wrench components also taken as they were at the start of the drink, "
                        "comma-separated (default Fz: how full the bottle was; 'none')")
    p.add_argument("--parametric", action="store_true",
                   help="pouring: a parametric HMM, whose states move with the @start inputs instead of emitting them")
    p.add_argument("--no-clamp", action="store_true",
                   help="pouring: do not clip the policy's joint targets to the range the teacher commanded")
    p.add_argument("--target", default="increment", choices=["increment", "absolute"],
                   help="pouring: learn q_cmd(t+1) - q(t) (default) or q_cmd(t+1) itself")
    p.add_argument("--action-lag", type=float, default=0.0, metavar="S",
                   help="pair the inputs at t with the action at t + S seconds (default 0)")
    p.add_argument("--transition-floor", type=float, default=TRANSITION_FLOOR,
                   help=f"GMRa: every HMM transition at least EPS / N per tick, so the filter can leave a state "
                        f"the demonstrations never left (default {TRANSITION_FLOOR}; 0: as fitted)")
    p.add_argument("--report", default=None, help="report folder (default: next to --out, <name>_report)")
    p.add_argument("--no-report", action="store_true", help="write no report")
    p.add_argument("--include-failed", action="store_true", help="also train on demos labelled success: false")


def run(args) -> int:
    from pathlib import Path

    from ..cli import print_json
    from ..dataset import DatasetConfig, load_sessions

    from ..hmm import HMMConfig
    from ..mifs import MIFSConfig

    # everything is validated before any session is read
    settings = TrainSettings(
        mifs=MIFSConfig(k=args.k, phi=0.3 if args.k is None and args.phi is None else args.phi),
        hmm=HMMConfig(n_restarts=args.restarts, covar_floor=args.covar_floor, n_jobs=args.jobs,
                      floor_mode=args.floor_mode),
        states=parse_states(args.states), regression=args.regression, seed=args.seed,
        joint_scale_rad=args.joint_scale, clamp_outputs=not args.no_clamp, transition_floor=args.transition_floor,
        parametric=args.parametric)
    if args.parametric and (args.task != "pouring" or not _start_inputs(args.start_inputs)):
        raise ConfigError("a parametric HMM needs @start inputs as its parameters: --task pouring with --start-inputs")
    chosen = {k: v for k, v in (("wrench_frame", args.wrench_frame), ("velocity_target", args.velocity_target))
              if v is not None}
    data = load_sessions(args.sessions, DatasetConfig(task=args.task, rate_hz=args.rate_hz,
                                                      skip_failed=not args.include_failed, next_target=args.target,
                                                      start_inputs=_start_inputs(args.start_inputs),
                                                      action_lag_s=args.action_lag,
                                                      joint_inputs=parse_joint_inputs(args.joint_inputs), **chosen))
    with _Progress(enabled=not args.json) as bar:
        result = train(data, settings, progress=bar.update)
        out = result.policy.save(args.out)
        report = None
        if not args.no_report:
            from ..report import write_report

            bar.update("report", 0, 1)
            folder = Path(args.report) if args.report else out.with_name(out.stem + "_report")
            report = write_report(result, folder)
            bar.update("report", 1, 1)
    summary = _summary(result, out, report)
    if args.json:
        print_json(summary)
    else:
        _print_summary(summary)
    return 0


def add_joint_inputs_argument(p, default: str = "none") -> None:
    """``--joint-inputs J,J`` (train, evaluate, demo): ball-in-box joint positions as inputs."""
    p.add_argument("--joint-inputs", default=default, metavar="J,J",
                   help=f"ball-in-box: these joints' measured positions are inputs beside the wrench, always on "
                        f"(5,6: the box's pitch and roll; 'none': the wrench alone, as in the paper; default {default})")


def add_joint_scale_argument(p) -> None:
    """``--joint-scale RAD`` (train, evaluate): the smallest scale of a joint-position input."""
    p.add_argument("--joint-scale", type=float, default=0.1,
                   help="smallest scale of a joint-position input, rad (default 0.1; 0: its own spread; "
                        "the demo uses 0.01)")


def parse_joint_inputs(text: str) -> tuple:
    """``"5,6"`` -> (5, 6); ``"none"`` -> (); the numbers are checked by ``DatasetConfig``."""
    if text.strip().lower() in ("", "none"):
        return ()
    try:
        return tuple(int(j) for j in text.split(","))
    except ValueError:
        raise ConfigError(f"--joint-inputs takes joint numbers 1-6 separated by commas (e.g. 5,6), got {text!r}") from None


def _start_inputs(text: str) -> tuple:
    return () if text.strip().lower() in ("", "none") else tuple(n.strip() for n in text.split(","))


def _summary(result, out, report) -> dict:
    bic = result.bic
    return {
        "policy": str(out), "report": None if report is None else str(report),
        "task": result.dataset.task, "demos": len(result.dataset.demos), "samples": result.dataset.n_samples,
        "rate_hz": result.dataset.rate_hz, "skipped": result.dataset.skipped,
        "selected": result.mifs.selected_names, "zeta": [round(z, 4) for z in result.mifs.zeta],
        "states": bic.states, "bic": [round(b, 2) for b in bic.bic.tolist()], "best_states": bic.best.n_states,
        "bic_at_edge": len(bic.states) > 1 and bic.best.n_states == max(bic.states),
        "not_converged": bic.not_converged, "fit_rmse": result.fit_rmse,
        "timings_s": {k: round(v, 3) for k, v in result.timings_s.items()},
    }


def _print_summary(s: dict) -> None:
    print(f"trained {s['task']} on {s['demos']} demonstrations ({s['samples']} samples at {s['rate_hz']:g} Hz)")
    if s["skipped"]:
        print(f"  skipped {len(s['skipped'])}: " + "; ".join(s["skipped"][:5]))
    print(f"  inputs (MIFS-U): {', '.join(s['selected'])}   zeta per step: {s['zeta']}")
    print(f"  BIC chose {s['best_states']} states from {s['states'][0]}-{s['states'][-1]}")
    if s["bic_at_edge"]:
        print(f"  note: that is the largest size tried; BIC may prefer more (widen --states, "
              f"e.g. {s['states'][0]}-{2 * max(s['states'])})")
    if s["not_converged"]:
        print(f"  warning: EM reached n_iter without converging for {s['not_converged']} states")
    print(f"  policy: {s['policy']}" + (f"   report: {s['report']}" if s["report"] else ""))
    print(f"  took {s['timings_s']['total']:.1f} s")


class _Progress:
    """A rich progress bar on stderr (silent when disabled or not a terminal)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()
        self._bar = None

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), console=Console(stderr=True), transient=True)
            self._bar.__enter__()
            self._tasks = {}
        return self

    def update(self, stage: str, done: int, total: int) -> None:
        if self._bar is None:
            return
        label = {"mifs": "MIFS-U input selection", "hmm": "HMM EM runs (BIC sweep)",
                 "replay": "replaying the demonstrations", "report": "writing the report"}.get(stage, stage)
        if stage not in self._tasks:
            self._tasks[stage] = self._bar.add_task(label, total=total)
        self._bar.update(self._tasks[stage], completed=done, total=total)

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.__exit__(*exc)
        return False
