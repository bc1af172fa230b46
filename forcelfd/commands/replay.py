"""``forcelfd replay``: a policy in closed loop on the simulated arm, trial by trial, scored.

Examples::

    forcelfd replay policy.json --task ball-in-box --sim --trials 10                 # positions 1..10
    forcelfd replay policy.json --trials 100 --positions random --jobs 2 --out replay/
    forcelfd replay --controller hand-coded --trials 10                              # a baseline
    forcelfd replay policy.json --regression gmr --positions 3,4 --trials 4
    forcelfd replay pour.json --task pouring --fill-ml 500,450,400 --trials 3      # one drink each

Each trial runs the teleoperation loop (simulated CAN nodes, compensation, CLS FIR, safety
supervisor) with the policy in the teacher's place and is recorded as one session file in
``--out`` (``--no-record``: none).  Trials cycle through ``--positions``; each has its own seed
from ``--seed`` and its index, so any ``--jobs`` gives the same results.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError, check_number
from . import add_jobs_argument, add_stall_argument, add_task_argument, stall_window

HELP = "reproduce: run a policy in closed loop on the simulated arm"


def parse_positions(text: str) -> list:
    """``"1-10"``, ``"3,4,9"`` or ``"random"`` -> list of starts."""
    if text == "random":
        return ["random"]
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-", 1))
            out = list(range(lo, hi + 1))
        else:
            out = [int(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(f"--positions takes 1-10, a list like 3,4,9 or random; got {text!r}") from None
    if not out or min(out) < 1 or max(out) > 10:
        raise ConfigError(f"--positions must lie in 1..10, got {text!r}")
    return out


def parse_fills(text: str) -> list[float]:
    """``"500,450"`` -> fill levels in ml (each in (0, 1000])."""
    try:
        out = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(f"--fill-ml takes a list of ml like 500,450; got {text!r}") from None
    if not out or not all(0 < v <= 1000 for v in out):
        raise ConfigError(f"--fill-ml values must lie in (0, 1000] ml, got {text!r}")
    return out


POSITIONS, FILLS = "1-10", "500,400,300,200"  # the defaults of --positions and --fill-ml


def task_starts(args, task) -> list:
    """The trials' starts from ``--positions`` or ``--fill-ml``, whichever ``task`` takes (its
    ``start_option``); the other one given is a ConfigError (it used to be ignored)."""
    own, other = ("fill_ml", "positions") if task.start_option == "fill_ml" else ("positions", "fill_ml")
    if getattr(args, other, None) is not None:
        flag = lambda name: "--" + name.replace("_", "-")  # noqa: E731
        raise ConfigError(f"{flag(other)} does not apply to {task.name}: its trials start from {flag(own)}")
    text = getattr(args, own, None)
    return parse_fills(text or FILLS) if own == "fill_ml" else parse_positions(text or POSITIONS)


def add_arguments(p) -> None:
    from ..task import STALL_S  # ReplayConfig.stall_s, without importing the replay for --help

    p.add_argument("policy", nargs="?", help="policy file (from forcelfd train)")
    add_task_argument(p)
    p.add_argument("--sim", action="store_true", help="on the simulated arm (the only arm there is; the default)")
    p.add_argument("--controller", default="policy", choices=["policy", "teacher", "hand-coded", "random"],
                   help="what acts: the policy (default), the scripted teacher or a baseline")
    p.add_argument("--regression", choices=["gmra", "gmr", "switch", "roger"],
                   help="override the policy's regression (roger: a ROGER policy only)")
    p.add_argument("--transition-floor", type=float, default=None, metavar="EPS",
                   help="override the policy's GMRa transition floor (0: the HMM's transitions as fitted)")
    p.add_argument("--trials", type=int, default=10, help="number of trials (default 10)")
    p.add_argument("--first-trial", type=int, default=0, metavar="K",
                   help="index of the first trial (default 0): trials K to K + trials - 1, with the starts and seeds "
                        "those trials have in a longer run (a set run in parts)")
    p.add_argument("--positions", default=None,
                   help=f"ball-in-box: initial positions the trials cycle through: 1-10, 3,4 or random (default {POSITIONS})")
    p.add_argument("--fill-ml", default=None,
                   help=f"pouring: fill levels (ml) the drinks cycle through (default {FILLS})")
    p.add_argument("--max-trial-s", type=float, default=20.0, help="time limit of a trial (default 20 s)")
    add_stall_argument(p, default=STALL_S)
    p.add_argument("--tail-s", type=float, default=0.0,
                   help="keep recording this long after the ball is out (default 0; a success model "
                        "wants about 1 s to see it, docs/success-models.md)")
    p.add_argument("--confidence-threshold", type=float, default=1e-3,
                   help="hold the arm when the policy's confidence stays below this (default 0.001; 0: never)")
    p.add_argument("--payload", help="payload file of the container (forcelfd identify); default: identify it "
                                    "once in the simulated world, into OUT/payload.json")
    p.add_argument("--out", default="replay", help="folder for the trial sessions (default replay/)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace trial sessions and payload.json already in --out (never the policy or payload read)")
    p.add_argument("--no-record", action="store_true", help="record no session files")
    p.add_argument("--success-model", default=None, metavar="FILE",
                   help="also score each trial with this success model (forcelfd success-model train): "
                        "the result's model_score has source 'model' beside the simulation's success")
    p.add_argument("--capture", action="store_true",
                   help="also log each trial's CAN frames, OUT/NAME.can/ft.blf and haptic.blf, on the session's clock")
    p.add_argument("--live", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="serve a Foxglove live view of each trial on ws://127.0.0.1:PORT (default 8765; --jobs 1)")
    add_jobs_argument(p, 1, "parallel trials")
    p.add_argument("--backend", default="loky", choices=["loky", "ray", "dask"],
                   help="trial runner: loky (local processes), ray or dask (docs/cluster.md)")
    p.add_argument("--address", default=None, help="a Ray cluster's or Dask scheduler's address (docs/cluster.md)")


def specs_from_args(args, payload: str | None = None) -> list:
    from ..app.replay import ControllerSpec, ReplayConfig, TrialSpec
    from ..parallel import trial_seed

    if args.trials < 1:
        raise ConfigError(f"--trials must be at least 1, got {args.trials}")
    first = getattr(args, "first_trial", 0)
    if not (isinstance(first, int) and first >= 0):
        raise ConfigError(f"--first-trial must be an integer >= 0, got {first!r}")
    if (args.controller == "policy") != bool(args.policy):
        raise ConfigError("give a policy file for --controller policy (and none for the others)")
    if (args.regression or args.transition_floor is not None) and args.controller != "policy":
        raise ConfigError("--regression and --transition-floor apply to a policy only")
    ctrl = ControllerSpec(args.controller, policy=args.policy, regression=args.regression,
                          transition_floor=args.transition_floor)
    task = ctrl.check_task(args.task)  # a baseline the task lacks: before the container is identified
    stall_s = stall_window(args)
    if not 0 <= args.tail_s <= 10:
        raise ConfigError(f"--tail-s must be in [0, 10] s, got {args.tail_s}")
    check_number(args.max_trial_s, "--max-trial-s", unit="seconds")  # named as the user gave it
    cfg = ReplayConfig(task=args.task, max_trial_s=args.max_trial_s, confidence_threshold=args.confidence_threshold,
                       payload=payload, tail_s=args.tail_s, stall_s=stall_s)
    if args.live is not None and args.jobs != 1:
        raise ConfigError("--live serves one trial at a time: use it with --jobs 1")
    if args.capture and args.no_record:
        raise ConfigError("--capture writes beside the trial sessions: drop --no-record")
    starts = task_starts(args, task)
    out = None if args.no_record else Path(args.out)
    specs = []
    for i in range(first, first + args.trials):
        start = starts[i % len(starts)]
        tag = task.start_tag(start)
        name = f"{ctrl.label.replace(':', '-')}-{tag}-{i}.mcap"
        specs.append(TrialSpec(ctrl, start, trial_seed(args.seed, "replay", i), cfg,
                               out=None if out is None else str(out / name), labels={"start": str(start), "index": i},
                               overwrite=args.overwrite, live=args.live,
                               capture=str(out / name.replace(".mcap", ".can")) if args.capture else None))
    return specs


def run(args) -> int:
    from ..app.replay import run_trial
    from ..cli import check_outputs, print_json
    from ..parallel import check_backend, run_parallel
    from ..policy import Policy
    from ..registry import get_task
    from ..stats import summarize

    check_backend(args.backend, args.address)
    specs = specs_from_args(args)  # every argument checked before anything runs
    identified = None if args.payload or args.no_record else Path(args.out) / "payload.json"
    check_outputs([s.out for s in specs if s.out] + ([identified] if identified else [])
                  + [Path(s.capture) / f"{n}.blf" for s in specs if s.capture for n in ("ft", "haptic")],
                  inputs=[args.policy, args.payload], overwrite=args.overwrite)
    if args.policy:
        Policy.load(args.policy, task=args.task)  # a corrupt file, another task's: one line before anything runs
    model = _success_model(args)
    payload = args.payload or _identify_once(args)
    try:
        specs = specs_from_args(args, payload)
        results = run_parallel(run_trial, specs, args.jobs, args.backend, progress=not args.json,
                               label="replay trials", address=args.address)
    finally:
        if args.no_record and not args.payload:  # the identification's own folder: nothing to keep
            import shutil

            shutil.rmtree(Path(payload).parent, ignore_errors=True)
    if model is not None:
        _model_scores(model, results)
    positional = get_task(args.task).positional_starts
    if not positional:
        for r in results:
            r["time_s"] = r["duration_s"]  # a drink's time: the whole drink
    summary = summarize(results, keys=("start",))
    if args.json:
        from ..provenance import run_versions

        doc = {"trials": results, "summary": summary, "versions": run_versions()}
        if positional:
            doc["failed_starts"] = failed_starts(results)
        print_json(doc)
        return 0
    print_summary(results, summary)
    return 0


def _success_model(args):
    """The ``--success-model`` file, loaded before any trial runs (None without one)."""
    if args.success_model is None:
        return None
    from ..success import load_for_task

    if args.no_record:
        raise ConfigError("--success-model reads the trials' sessions; it cannot be used with --no-record")
    return load_for_task(args.success_model, args.task)


def _model_scores(model, results: list[dict]) -> None:
    """Each result's ``model_score`` (source "model") from its recorded session (one trial a
    session); the trial's own ``success`` is the simulation's (``success_source``)."""
    from ..success import score_trials

    score_trials(model, results, lambda i, r: (r["session"], None) if r.get("session") else None)


def failed_starts(results: list[dict]) -> list[list[float]]:
    """The ball-in-box starts ``[x, y]`` (m, box frame) of the trials that did not succeed:
    where to record corrective demonstrations (``forcelfd teleop --starts``)."""
    return [list(r["start_xy"]) for r in results if not r["success"] and r.get("start_xy") is not None]


def starts_argument(points: list[list[float]]) -> str:
    """``[[x, y], ...]`` as ``forcelfd teleop --starts`` takes it: ``"x,y;x,y"``."""
    return ";".join(f"{x:g},{y:g}" for x, y in points)


def _identify_once(args) -> str:
    """One identification of the empty container for all trials (as a lab does once)."""
    import tempfile

    from ..app.replay import identify_payload_file

    folder = Path(tempfile.mkdtemp(prefix="forcelfd-payload-")) if args.no_record else Path(args.out)
    return str(identify_payload_file(folder / "payload.json", args.task, args.seed, overwrite=args.overwrite))


def print_summary(results: list[dict], summary: list[dict]) -> None:
    ok = sum(r["success"] for r in results)
    held = sum(r["outcome"] == "held" for r in results)
    what = "took the ball out" if "poured_ml" not in results[0] else "poured 100 +/- 15 ml"
    from ..stats import success_interval

    lo, hi = success_interval(ok, len(results))
    print(f"{results[0]['controller']}: {ok}/{len(results)} trials {what} (95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)"
          + (f", {held} held (confidence too low)" if held else ""))
    for r in results:
        if "poured_ml" in r:
            glass = r.get("model_score", {}).get("volume")
            print(f"  drink from {r['fill_ml']:.0f} ml: poured {r['poured_ml']:.0f} ml, {r['outcome']}"
                  + ("" if r.get("returned") else ", not back at the start pose")
                  + ("" if glass is None else f"; by the recorded force {glass['glass_ml']:.0f} ml in the glass"))
    print(f"{'start':>7} {'trials':>6} {'success':>8} {'mean time':>10} {'std':>6}")
    for r in summary:
        mean = "-" if r["mean_s"] is None else f"{r['mean_s']:.2f} s"
        std = "-" if r["std_s"] is None else f"{r['std_s']:.2f}"
        print(f"{r['start']:>7} {r['n']:>6} {100 * r['success']:>7.0f}% {mean:>10} {std:>6}")
    scored = [r for r in results if "model_score" in r]
    if scored:
        agree = sum(r["model_score"]["success"] == r["success"] for r in scored)
        print(f"success model: {sum(r['model_score']['success'] for r in scored)}/{len(scored)} successes by the "
              f"recorded force; agrees with the simulation on {agree}/{len(scored)}")
    tally = {o: sum(r["outcome"] == o for r in results) for o in sorted({r["outcome"] for r in results})}
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in tally.items()))
    failed = failed_starts(results)  # ball-in-box only: pouring trials have no start_xy
    if failed:
        print(f'failed from (x, y in m, box frame): "{starts_argument(failed)}"  '
              "(forcelfd teleop --starts records demonstrations there)")
    kept = [r["session"] for r in results if r.get("session")]
    if kept:
        print(f"sessions: {len(kept)} files in {Path(kept[0]).parent}")
