"""``forcelfd train``: sessions -> MIFS-U inputs -> HMM chosen by BIC -> GMRa policy file and report.

    forcelfd train sessions/ --task ball-in-box --out policy.json
    forcelfd train a.mcap b.mcap --task pouring --k 3 --states 3-8 --out pour.json --report pour_report

The argument parser over :func:`forcelfd.learn.train` (the pipeline) and
:func:`forcelfd.report.write_report`.
"""

from __future__ import annotations

import sys

from ..errors import ConfigError, PolicyError
from . import add_jobs_argument, add_task_argument, refuse_given
from ..learn import DEFAULT_CRITERION, TRANSITION_FLOOR, TrainSettings, train

HELP = "learn: select inputs (MIFS-U), fit an HMM (BIC), write a GMRa policy"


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
    add_task_argument(p, "task to learn")
    p.add_argument("--out", default="policy.json", help="policy file to write (default policy.json)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing policy file and report (never one of the sessions it reads)")
    sel = p.add_mutually_exclusive_group()
    sel.add_argument("--k", type=int, help="keep exactly K inputs (MIFS-U)")
    sel.add_argument("--phi", type=float, help="keep inputs while zeta >= PHI (default 0.3 when --k is not given)")
    p.add_argument("--states", default="2-10", help="HMM state counts for the BIC sweep (default 2-10)")
    p.add_argument("--criterion", default=DEFAULT_CRITERION, choices=["bic-ess", "bic"],
                   help="how the state count is chosen: BIC with the effective sample size T / tau (default; "
                        "50 Hz samples are correlated) or plain BIC, reported beside it either way")
    p.add_argument("--model", default="hmm", choices=["hmm", "hdp", "roger"],
                   help="what learns the states: an HMM by the BIC sweep (default), the sticky HDP-HMM, or "
                        "ROGER's experts (docs/multimap.md)")
    p.add_argument("--hdp-ess", action="store_true",
                   help="--model hdp: the emission likelihood to the power 1/tau (the samples count as T/tau, "
                        "as BIC-ESS counts them; docs/multimap.md)")
    add_expert_arguments(p)
    p.add_argument("--regression", default=None, choices=["gmra", "gmr", "switch", "roger"],
                   help="regression in the policy (default: gmra; switch with --model hdp; roger with --model roger)")
    p.add_argument("--rate-hz", type=float, default=50.0, help="learning and policy tick rate (default 50)")
    p.add_argument("--wrench-frame", default=None, choices=["base", "sensor"],
                   help="axes of the wrench inputs (default: the dataset's, see docs/learning.md)")
    p.add_argument("--velocity-target", default=None, choices=["tick-mean", "instant"],
                   help="ball-in-box velocity targets (default: the dataset's, see docs/learning.md)")
    p.add_argument("--restarts", type=int, default=2, help="EM restarts per state count (default 2)")
    add_jobs_argument(p, 2, "parallel EM runs")
    p.add_argument("--covar-floor", type=float, default=1e-3, help="smallest state variance, standardised units")
    p.add_argument("--floor-mode", default="clip", choices=["clip", "prior"],
                   help="how the floor acts: eigenvalues clipped after each M-step (default) or an inverse-Wishart prior")
    add_joint_scale_argument(p)
    add_joint_inputs_argument(p)
    p.add_argument("--start-inputs", default=TARGET_OPTIONS["start_inputs"],
                   help="pouring: wrench components also taken as they were at the start of the drink, "
                        "comma-separated (default Fz: how full the bottle was; 'none')")
    p.add_argument("--parametric", action="store_true",
                   help="pouring: a parametric HMM, whose states move with the @start inputs instead of emitting them")
    p.add_argument("--no-clamp", action="store_true",
                   help="pouring: do not clip the policy's joint targets to the range the teacher commanded")
    p.add_argument("--target", default=TARGET_OPTIONS["target"], choices=["increment", "absolute"],
                   help="pouring: learn q_cmd(t+1) - q(t) (default) or q_cmd(t+1) itself")
    p.add_argument("--action-lag", type=float, default=0.0, metavar="S",
                   help="pair the inputs at t with the action at t + S seconds (default 0)")
    p.add_argument("--transition-floor", type=float, default=TRANSITION_FLOOR,
                   help=f"GMRa: every HMM transition at least EPS / N per tick, so the filter can leave a state "
                        f"the demonstrations never left (default {TRANSITION_FLOOR}; 0: as fitted)")
    p.add_argument("--report", default=None, help="report folder (default: next to --out, <name>_report)")
    p.add_argument("--no-report", action="store_true", help="write no report")
    p.add_argument("--include-failed", action="store_true", help="also train on demos labelled success: false")
    add_end_at_success_argument(p)


def run(args) -> int:
    from pathlib import Path

    from ..cli import check_outputs, print_json
    from ..dataset import DatasetConfig, load_sessions, session_files
    from ..session import OutputFile

    from ..hmm import HMMConfig
    from ..mifs import MIFSConfig
    from ..registry import get_task

    # everything is validated before any session is read
    settings = TrainSettings(
        mifs=MIFSConfig(k=args.k, phi=0.3 if args.k is None and args.phi is None else args.phi),
        hmm=HMMConfig(n_restarts=args.restarts, covar_floor=args.covar_floor, n_jobs=args.jobs,
                      floor_mode=args.floor_mode, criterion=args.criterion),
        states=parse_states(args.states), seed=args.seed, model=args.model,
        hdp=_hdp_config(args) if args.model == "hdp" else None, expert=args.expert, sogp=state_sogp_config(args),
        regression=args.regression or {"hmm": "gmra", "hdp": "switch", "roger": "roger"}[args.model],
        joint_scale_rad=args.joint_scale, clamp_outputs=not args.no_clamp, transition_floor=args.transition_floor,
        parametric=args.parametric)
    if args.parametric and (get_task(args.task).action != "q_cmd" or not _start_inputs(args.start_inputs)):
        raise ConfigError("a parametric HMM needs @start inputs as its parameters: --task pouring with --start-inputs")
    _refuse_the_other_actions_options(args, get_task(args.task).action)
    chosen = {k: v for k, v in (("wrench_frame", args.wrench_frame), ("velocity_target", args.velocity_target))
              if v is not None}
    config = DatasetConfig(task=args.task, rate_hz=args.rate_hz, skip_failed=not args.include_failed,
                           next_target=args.target, start_inputs=_start_inputs(args.start_inputs),
                           action_lag_s=args.action_lag, joint_inputs=parse_joint_inputs(args.joint_inputs),
                           end_at_success=args.end_at_success, **chosen)
    files, notes = session_files(args.sessions)
    out = Path(args.out)
    folder = None if args.no_report else Path(args.report) if args.report else out.with_name(out.stem + "_report")
    check_outputs([out] + ([folder] if folder else []), inputs=files, overwrite=args.overwrite)
    with _Progress(enabled=not args.json) as bar:
        with OutputFile(out, overwrite=args.overwrite, error=PolicyError) as reserved:  # a second train fails now
            data = load_sessions(files, config)
            data.skipped[:0] = notes
            result = train(data, settings, progress=bar.update)
            result.policy.save(reserved.part)
        report = None
        if folder is not None:
            from ..report import write_report

            bar.update("report", 0, 1)
            report = write_report(result, folder)
            bar.update("report", 1, 1)
    summary = _summary(result, out, report)
    if args.json:
        print_json(summary)
    else:
        _print_summary(summary)
    return 0


def _hdp_config(args):
    from ..hdphmm import HDPConfig

    return HDPConfig(ess=args.hdp_ess)


def add_expert_arguments(p) -> None:
    """``--expert linear|sogp`` and the SOGP experts' w and sigma_0 (``--model hdp``)."""
    from ..multimap_learn import StateSOGPConfig

    d = StateSOGPConfig()
    p.add_argument("--expert", default=None, choices=["linear", "sogp"],
                   help="--model hdp, switch: each state's regressor, an SOGP trained on its samples as seed 002 "
                        "has it (the default there) or its Gaussian's conditional, linear (docs/multimap.md)")
    p.add_argument("--sogp-width", type=float, default=d.width, metavar="W",
                   help=f"--expert sogp: the RBF width on the inputs mapped to [-1, 1] (default {d.width:g})")
    p.add_argument("--sogp-noise", type=float, default=d.noise_std, metavar="SIGMA0",
                   help=f"--expert sogp: the noise prior sigma_0, standardised outputs (default {d.noise_std:g})")


def state_sogp_config(args):
    """The :class:`forcelfd.multimap_learn.StateSOGPConfig` of ``--sogp-width``/``--sogp-noise``
    (None with ``--expert linear`` or a model other than hdp)."""
    from ..multimap_learn import StateSOGPConfig

    if args.expert == "linear" or args.model != "hdp":
        return None
    return StateSOGPConfig(width=args.sogp_width, noise_std=args.sogp_noise)


def add_end_at_success_argument(p) -> None:
    """``--end-at-success`` / ``--no-end-at-success`` (train, evaluate, demo):
    ``DatasetConfig.end_at_success``; not given (None): the task's default."""
    import argparse

    p.add_argument("--end-at-success", action=argparse.BooleanOptionalAction, default=None,
                   help="end each successful demo at its labelled success time, without what was recorded after "
                        "(forcelfd teleop keeps 0.2 s); default: on for ball-in-box, off for pouring; "
                        "--no-end-at-success trains on everything recorded (docs/learning.md)")


def add_joint_inputs_argument(p, default: str = "none") -> None:
    """``--joint-inputs J,J`` (train, evaluate, demo): ball-in-box joint positions as inputs."""
    p.add_argument("--joint-inputs", default=default, metavar="J,J",
                   help=f"ball-in-box: these joints' measured positions are inputs beside the wrench, always on "
                        f"(4,6: the box's pitch and roll; 'none': the wrench alone, as in the paper; default {default})")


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
        raise ConfigError(f"--joint-inputs takes joint numbers 1-6 separated by commas (e.g. 4,6), got {text!r}") from None


# the options of one kind of action, with their defaults: given to a task of the other kind they
# used to be ignored (docs/learning.md, "Data")
TARGET_OPTIONS = {"target": "increment", "start_inputs": "Fz", "no_clamp": False}  # joint targets (pouring)
VELOCITY_OPTIONS = {"velocity_target": None}  # joint velocities (ball-in-box)


def _refuse_the_other_actions_options(args, action: str) -> None:
    other, kind = (TARGET_OPTIONS, "joint targets") if action == "dq_cmd" else (VELOCITY_OPTIONS, "joint velocities")
    refuse_given(args, other, f"is for tasks that learn {kind}; {args.task} does not: leave it out")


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
        "criterion": bic.criterion, "bic_ess": [round(b, 2) for b in bic.bic_ess.tolist()],
        "tau": round(float(bic.tau), 2), "n_samples": int(bic.n_samples), "n_eff": round(float(bic.n_eff), 1),
        "choices": bic.choices, "runner_up": bic.runner_up,
        "bic_at_edge": len(bic.states) > 1 and bic.best.n_states == max(bic.states),
        "states_skipped": list(getattr(bic, "skipped", ())),
        "not_converged": bic.not_converged, "fit_rmse": result.fit_rmse,
        "timings_s": {k: round(v, 3) for k, v in result.timings_s.items()},
    }


def _print_summary(s: dict) -> None:
    print(f"trained {s['task']} on {s['demos']} demonstrations ({s['samples']} samples at {s['rate_hz']:g} Hz)")
    if s["skipped"]:
        print(f"  skipped {len(s['skipped'])}:")
        for what in s["skipped"]:
            print(f"    {what}")
    print(f"  inputs (MIFS-U): {', '.join(s['selected'])}   zeta per step: {s['zeta']}")
    if s["criterion"] in ("hdp", "roger"):
        what = "the HDP-HMM found" if s["criterion"] == "hdp" else "ROGER found"
        print(f"  {what} {s['best_states']} {'states' if s['criterion'] == 'hdp' else 'experts'}   "
              f"(tau {s['tau']:.1f} ticks, T {s['n_samples']})")
        print(f"  policy: {s['policy']}" + (f"   report: {s['report']}" if s["report"] else ""))
        print(f"  took {s['timings_s']['total']:.1f} s")
        return
    name = "BIC-ESS" if s["criterion"] == "bic-ess" else "BIC"
    other = "plain BIC" if s["criterion"] == "bic-ess" else "BIC-ESS"
    nxt = s["runner_up"]
    print(f"  {name} chose {s['best_states']} states from {s['states'][0]}-{s['states'][-1]}"
          + (f", next {nxt['states']} by {nxt['margin']:g}" if nxt else "")
          + f"   (tau {s['tau']:.1f} ticks, T {s['n_samples']}, T/tau {s['n_eff']:.0f}; {other}: "
          f"{s['choices']['bic' if s['criterion'] == 'bic-ess' else 'bic-ess']})")
    if s["states_skipped"]:
        print(f"  note: {s['n_samples']} samples support at most {max(s['states'])} states here (two samples per "
              f"free parameter), so {', '.join(map(str, s['states_skipped']))} were not tried; record more "
              "demonstrations for more")
    elif s["bic_at_edge"]:
        print(f"  note: that is the largest size tried; {name} may prefer more (widen --states, "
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
                 "replay": "replaying the demonstrations", "report": "writing the report",
                 "hdp": "HDP-HMM Gibbs sweeps", "roger": "ROGER particle filter"}.get(stage, stage)
        if stage not in self._tasks:
            self._tasks[stage] = self._bar.add_task(label, total=total)
        self._bar.update(self._tasks[stage], completed=done, total=total)

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.__exit__(*exc)
        return False
