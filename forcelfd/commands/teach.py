"""``forcelfd teach``: interactive teaching, the teleop loop with the learners inside.

Examples::

    forcelfd teach --policy bib.json --demos sessions/ --task ball-in-box --trials 10 --out teach.mcap
    forcelfd teach --policy pour.json --demos pour_sessions/ --task pouring --fill-ml 500,300 --trials 4 \\
        --out pour_teach.mcap --save-policy pour_refined.json
    forcelfd teach --policy bib.json --demos sessions/ --learners sogp --no-refit --trials 5 --out sogp.mcap
    forcelfd teach --policy bib.json --demos sessions/ --dagger --trials 20 --positions random --out dagger.mcap \\
        --save-policy bib_dagger.json
    forcelfd teach --policy bib.json --demos sessions/ --realtime --live --trials 5 --out wall.mcap
    forcelfd teach --policy bib.json --demos sessions/ --realtime --in-process --trials 5 --out wall.mcap

On the simulated default (simulated CAN nodes, MuJoCo arm): the policy's GMRa and an online
SOGP act by confidence, a default holds the arm and requests a demonstration when neither is
confident enough, and the scripted teacher intervenes by the task's rules (ball-in-box: steers
when the ball stalls; pouring: returns the bottle when it sees the drink poured) with its
reaction delay.  SOGP learns online from what is executed; GMRa is refitted between trials on
the demonstrations plus the corrections (``--no-refit``: not).  One session file; ``forcelfd
inspect`` prints its teaching profile.  ``--dagger``: one DAgger round instead (the policy alone,
the scripted teacher labelling every state it visits; ``--save-policy`` the policy retrained on
the demonstrations plus the labelled rollouts).  ``--realtime``: on the wall clock, the world,
the intervening teacher and the simulated CAN nodes in a device process (its take-over reaches
the loop as the handle's button over the haptic bus, the request as a cue felt in the handle's
force); ``--in-process``: all in this process.  See docs/teaching.md.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError, check_number
from . import add_bus_arguments, add_task_argument, add_wiring_arguments, check_wiring, hardware_given
from .replay import FILLS, POSITIONS

HELP = "teach interactively: a learner in the loop, the teacher takes over, the learner learns"


def add_arguments(p) -> None:
    p.add_argument("--policy", required=True, help="policy file (forcelfd train) of the task")
    p.add_argument("--demos", nargs="+", required=True, metavar="SESSION",
                   help="the session files or folders the policy was trained on (confidence calibration, "
                        "SOGP seeding, GMRa refits)")
    add_task_argument(p)
    p.add_argument("--learners", default="gmra,sogp", help="which learners act: gmra, sogp or gmra,sogp (default)")
    p.add_argument("--trials", type=int, default=10, help="number of trials (default 10)")
    p.add_argument("--positions", default=None,
                   help=f"ball-in-box: starts the trials cycle through: 1-10, 3,4 or random (default {POSITIONS})")
    p.add_argument("--fill-ml", default=None, help=f"pouring: fill levels (ml) the trials cycle through (default {FILLS})")
    p.add_argument("--max-trial-s", type=float, default=20.0, help="time limit of a trial (default 20 s)")
    p.add_argument("--no-refit", action="store_true", help="keep the GMRa policy as it is (no refit between trials)")
    p.add_argument("--no-seed-sogp", action="store_true",
                   help="the SOGP starts empty and learns only from this session (default: from the --demos first)")
    p.add_argument("--no-teacher", action="store_true",
                   help="nobody takes the handle: the learners alone in closed loop (with --default-confidence 0 "
                        "the most confident always acts)")
    p.add_argument("--dagger", action="store_true",
                   help="DAgger's round: the policy's GMRa alone (no teacher takes the handle, no refit, the default "
                        "never holds), the scripted teacher labels every tick it visits; --save-policy writes the "
                        "policy retrained, by its own training settings, on --demos plus the labelled rollouts")
    p.add_argument("--refit-iter", type=int, default=10, help="EM iterations of a refit (default 10)")
    p.add_argument("--correction-lag", type=float, default=0.0, metavar="S",
                   help="pair each corrective action with the inputs S seconds before it, the teacher's reaction "
                        "time (default 0: its own tick; docs/teaching.md)")
    p.add_argument("--blend-s", type=float, default=None, help="hand-over ramp, s (default 0.3)")
    p.add_argument("--default-confidence", type=float, default=None,
                   help="the default's confidence (default 0.1, seed 001's)")
    p.add_argument("--payload", help="payload file of the container (forcelfd identify); default: identify it first")
    p.add_argument("--out", required=True, help="the session file to write (.mcap)")
    p.add_argument("--save-policy", default=None, metavar="PATH", help="write the refitted GMRa policy here")
    p.add_argument("--figure", default=None, metavar="PNG",
                   help="draw the teaching profile (teaching time over session time, seed 001's Fig. 6) and the "
                        "learner's success against the teacher's minutes here")
    p.add_argument("--success-model", default=None, metavar="FILE",
                   help="also score each trial from the session's recorded force with this success model "
                        "(forcelfd success-model train): model_score, source 'model', beside the simulation's success")
    p.add_argument("--overwrite", action="store_true", help="replace --out / --save-policy / --figure if they exist")
    p.add_argument("--realtime", action="store_true",
                   help="run on the wall clock (a person at the handle); the simulated devices, world and teacher "
                        "in their own process (as hardware is), the learners and the recording in this one")
    add_wiring_arguments(p, "the world, the intervening teacher and the simulated CAN nodes (its take-over and the "
                            "request's cue cross the haptic bus)")
    add_bus_arguments(p)
    p.add_argument("--rt-priority", type=int, default=None, metavar="PRIO",
                   help="with --realtime: ask for SCHED_FIFO at this priority (1-99)")
    p.add_argument("--cpu", type=int, default=None, help="with --realtime: pin the loop to this CPU")
    p.add_argument("--live", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="serve a Foxglove live view of the loop on ws://127.0.0.1:PORT (default 8765; docs/live.md)")


def config_from_args(args):
    import dataclasses

    from ..app.interactive import InteractiveConfig
    from ..arbitration import ArbitrationConfig

    if args.trials < 1:
        raise ConfigError(f"--trials must be at least 1, got {args.trials}")
    check_wiring(args, hardware_given(args))
    arb = {}
    if args.blend_s is not None:
        arb["blend_s"] = check_number(args.blend_s, "--blend-s", strict=False, unit="seconds")
    if args.default_confidence is not None:
        c = args.default_confidence
        if not 0.0 <= c < ArbitrationConfig.teacher_confidence:  # named as given; NaN fails too
            raise ConfigError(f"--default-confidence must be in [0, {ArbitrationConfig.teacher_confidence:g}) "
                              f"(below the teacher's), got {c}")
        arb["default_confidence"] = c
    learners = tuple(n.strip() for n in args.learners.split(",") if n.strip())
    dagger = getattr(args, "dagger", False)
    if dagger:  # the batch policy rolled out alone: GMRa acts throughout, the teacher only labels
        if args.learners != "gmra,sogp" and learners != ("gmra",):
            raise ConfigError("--dagger rolls out the policy's GMRa alone: leave out --learners")
        learners = ("gmra",)
        arb.setdefault("default_confidence", 0.0)
    return InteractiveConfig(task=args.task, learners=learners,
                             arbitration=dataclasses.replace(ArbitrationConfig(), **arb),
                             refit=not (args.no_refit or dagger), refit_iter=args.refit_iter,
                             correction_lag_s=args.correction_lag,
                             max_trial_s=args.max_trial_s, payload=args.payload, seed_sogp=not args.no_seed_sogp,
                             teacher=not (args.no_teacher or dagger), dagger=dagger,
                             realtime=args.realtime, rt_priority=args.rt_priority, cpu=args.cpu, live=args.live,
                             in_process=args.in_process, ft_bus=args.ft_bus, haptic_bus=args.haptic_bus,
                             arm_bus=args.arm_bus, ft_device=args.ft_device, haptic_device=args.haptic_device,
                             arm=args.arm)


def run(args) -> int:
    from ..app.interactive import InteractiveSession, teaching_profile
    from ..cli import check_outputs, print_json
    from ..parallel import trial_seed
    from ..registry import get_task
    from ..session import OutputFile, SessionReader
    from ..stats import success_interval
    from .replay import task_starts

    config = config_from_args(args)
    task = get_task(args.task)
    starts = task_starts(args, task)
    out = Path(args.out)
    outputs = [out] + [Path(p) for p in (args.save_policy, args.figure) if p]
    check_outputs(outputs, inputs=[args.policy, args.payload, args.success_model, *args.demos], overwrite=args.overwrite)
    model = None
    if args.success_model:
        from ..success import load_for_task

        model = load_for_task(args.success_model, args.task)  # a bad file: one line before any trial
    reserved = OutputFile(out, overwrite=args.overwrite)
    try:
        session = InteractiveSession(args.policy, args.demos, config, seed=args.seed, out=reserved)
    except BaseException:
        reserved.discard()
        raise
    progress = None if args.json else _progress
    with session:
        results = session.trials([starts[i % len(starts)] for i in range(args.trials)],
                                 [trial_seed(args.seed, "teach", i) for i in range(args.trials)], progress=progress)
        dagger = None
        if args.save_policy and config.dagger:
            dagger = _retrain(session, args.save_policy)
        elif args.save_policy:
            session.save_policy(args.save_policy)
        refits = session.refits
    profile = teaching_profile(SessionReader(out))
    if model is not None:
        from ..success import score_trials

        score_trials(model, results, lambda i, r: (out, i))  # the session's demonstration i is trial i
    if args.figure:
        from ..figures import figure, plot_success_vs_teacher_time, plot_teaching_profile

        with figure(args.figure, (10.0, 3.6), ncols=2) as (left, right):
            plot_teaching_profile(left, profile)
            plot_success_vs_teacher_time(right, profile)
    ok = sum(bool(r["success"]) for r in results)
    lo, hi = success_interval(ok, len(results))
    doc = {"trials": results, "successes": ok, "n": len(results), "success_interval_95": [lo, hi],
           "profile": profile, "refits": refits, "session": str(out), "policy_out": args.save_policy,
           "figure": args.figure, "dagger": dagger}
    if args.json:
        print_json(doc)
        return 0
    print(f"{ok}/{len(results)} trials succeeded (95 % interval {100 * lo:.0f}-{100 * hi:.0f} %); session {out}")
    print_profile(profile)
    if dagger:
        print(f"DAgger: {dagger['labelled_demos']} labelled rollouts ({dagger['labelled_samples']} samples) + "
              f"{dagger['demos']} demonstrations -> {args.save_policy} (inputs {', '.join(dagger['selected'])}, "
              f"{dagger['states']} states)")
    elif args.save_policy:
        print(f"refitted policy: {args.save_policy} ({len(refits)} refits)")
    return 0


def _retrain(session, path) -> dict:
    """DAgger's aggregate: the policy's own training on its demonstrations plus the labelled
    rollouts, saved to ``path``."""
    from ..dagger import retrain, settings_from_policy

    result = retrain(session.dataset, session.labelled, settings_from_policy(session.policy))
    result.policy.save(path)
    return {"labelled_demos": len(session.labelled), "labelled_samples": int(sum(len(d) for d in session.labelled)),
            "demos": len(session.dataset.demos), "selected": list(result.mifs.selected_names),
            "states": int(result.bic.best.n_states)}


def _progress(done: int, total: int, r: dict) -> None:
    cycles = r.get("cycles", {})
    print(f"  trial {done}/{total}: {'success' if r['success'] else r.get('outcome', 'failed')}; in control "
          + ", ".join(f"{k} {v / 1000:.1f} s" for k, v in cycles.items() if v > 0))


def print_profile(profile: dict | None) -> None:
    """The teaching profile (``forcelfd inspect`` prints the same)."""
    if not profile:
        return
    frac = ", ".join(f"{k} {100 * v:.0f} %" for k, v in profile["fraction"].items() if v)
    conf = ", ".join(f"{k} {v:.2f}" for k, v in profile["mean_confidence"].items() if v is not None)
    print(f"teaching  {profile['trials']} trials; in control: {frac}")
    print(f"          teacher {profile['teacher_minutes']:.2f} min, {profile['requests']} demonstration requests, "
          f"{profile['hand_overs']} hand-overs, {profile['refits']} refits; mean confidence {conf or '-'}")
