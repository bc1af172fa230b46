"""``forcelfd evaluate``: the paper's experiments (section 6) in the simulation.

Examples::

    forcelfd evaluate --out results/                       # records the paper's 40 demonstrations first
    forcelfd evaluate sessions/ --out results/ --jobs 2    # from recorded sessions
    forcelfd evaluate sessions/ --experiments ball-in-box --random-trials 200 --out results/
    forcelfd evaluate --quick --out /tmp/quick             # a small run (minutes), same code path
    forcelfd evaluate sessions/ --experiments pouring --pouring-conditions interpolated --pouring-trials 22
    forcelfd evaluate sessions/ --out /shared/results --backend ray --address head:6379   # on a cluster

A ball-in-box trial runs until the ball is out or ``--eventual-s`` (300 s) has passed, with no
stall rule (``--stall-s 0``), as the paper scores (the robot keeps trying); the success within
``--max-trial-s`` (20 s) is taken from the same trials.  ``--eventual-s 60 --stall-s 5`` is the
scoring of the runs before 2026-12-25 (docs/results.md).  Each pouring drink is poured by the policy and by the scripted teacher
from the same fill level and bottle, and the tilt trajectories are compared.

Writes ``results.md`` (tables), ``results_*.png`` (figures), ``results.json`` (every trial),
``policy.json`` with its training report, the fixed-size policies and the sessions of the
failed trials (``--keep-sessions``).  Trials run in parallel (``--jobs``, ``--backend``,
``--address``: docs/cluster.md) with seeds from ``--seed``, the experiment and the trial index: any ``--jobs`` gives the same
numbers.
"""

from __future__ import annotations

from pathlib import Path

HELP = "reproduce the paper's experiments as tables and figures"

QUICK = {"trials_per_position": 1, "random_trials": 10, "baseline_random_trials": 2, "state_counts": (2, 5),
         "state_random_trials": 2, "pouring_trials": 1}
QUICK_EVENTUAL_S = 60.0  # a small run's trials: minutes, not the paper's score


def add_arguments(p) -> None:
    from ..app.experiments import EXPERIMENTS, KEEP, POUR_CONDITIONS, EvalConfig
    from ..parallel import BACKENDS
    from ..learn import DEFAULT_CRITERION
    from . import add_jobs_argument, add_stall_argument
    from .train import add_end_at_success_argument, add_expert_arguments, add_joint_inputs_argument, add_joint_scale_argument

    p.add_argument("sessions", nargs="*", help="ball-in-box training sessions (.mcap files or folders); none: record")
    p.add_argument("--pouring-sessions", nargs="*", default=None, help="pouring training sessions; none: record")
    p.add_argument("--out", default="results", help="output folder (default results/: a new or empty folder, "
                                                   "unless --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="write into a folder that holds files, replacing the "
                                                          "previous run's")
    p.add_argument("--experiments", default=",".join(EXPERIMENTS), help=f"comma list of {', '.join(EXPERIMENTS)}")
    p.add_argument("--demos", type=int, default=40, help="demonstrations to record when no sessions are given (40)")
    p.add_argument("--bottles", type=int, default=3, help="pouring bottles of four drinks to record (3)")
    p.add_argument("--pouring-trials", type=int, default=2, help="drinks per fill level (2)")
    p.add_argument("--trials-per-position", type=int, default=4, help="trials per controller and position (4)")
    p.add_argument("--random-trials", type=int, default=100, help="random starts for GMRa, GMR and the teacher (100)")
    p.add_argument("--baseline-random-trials", type=int, default=20, help="random starts for the baselines (20)")
    p.add_argument("--states", default="2-9", help="HMM sizes of the model-size experiment (2-9)")
    p.add_argument("--state-random-trials", type=int, default=10, help="random starts per model size (10)")
    p.add_argument("--state-trials-per-position", type=int, default=1,
                   help="trials per model size and position (1)")
    p.add_argument("--max-trial-s", type=float, default=20.0,
                   help="the strict limit: a ball-in-box success within it counts also as strict (20 s)")
    p.add_argument("--eventual-s", type=float, default=None,
                   help="a ball-in-box trial's time limit: the robot keeps trying until then (300 s; --quick: 60 s)")
    add_stall_argument(p, default=EvalConfig.stall_s, what="a ball-in-box trial")
    add_stall_argument(p, default=EvalConfig.pouring_stall_s, flag="--pouring-stall-s", what="a drink")
    p.add_argument("--pouring-conditions", default=",".join(POUR_CONDITIONS),
                   help=f"pouring fill levels, a comma list of {', '.join(POUR_CONDITIONS)} (all)")
    p.add_argument("--quick", action="store_true",
                   help="a small run: 1 trial per position, 10 random, 2 and 5 states, 1 drink per fill level, "
                        "60 s trials")
    add_jobs_argument(p, 2, "parallel trials")
    p.add_argument("--backend", default="loky", choices=BACKENDS,
                   help="trial runner: loky (local processes), ray or dask (the forcelfd[ray] / [dask] extras)")
    p.add_argument("--address", default=None,
                   help="a running Ray cluster (host:6379, ray://host:10001) or Dask scheduler (tcp://host:8786) "
                        "to run the trials on; none: a local runtime of --jobs workers (docs/cluster.md)")
    p.add_argument("--keep-sessions", default="failures", choices=KEEP, help="trial sessions to keep (failures)")
    p.add_argument("--k", type=int, help="MIFS-U: keep exactly K inputs (default: phi = 0.3)")
    p.add_argument("--phi", type=float, help="MIFS-U threshold (default 0.3)")
    p.add_argument("--criterion", default=DEFAULT_CRITERION, choices=["bic-ess", "bic"],
                   help="the HMM's size: BIC with the effective sample size (default) or plain BIC")
    p.add_argument("--model", default="hmm", choices=["hmm", "hdp", "roger"],
                   help="both tasks: the states by the BIC sweep (default), the sticky HDP-HMM or ROGER; "
                        "with hdp or roger the policy's own regression (switch, ROGER) runs beside GMRa and "
                        "GMR (pouring: beside GMRa) on the same states and trials (docs/multimap.md)")
    p.add_argument("--hdp-ess", action="store_true", help="--model hdp: emissions tempered by 1/tau")
    add_expert_arguments(p)
    add_joint_inputs_argument(p)
    add_joint_scale_argument(p)
    add_end_at_success_argument(p)


def _model_settings(args) -> dict:
    from ..errors import ConfigError
    from .train import state_sogp_config

    if args.model == "hmm":
        if args.expert == "sogp":
            raise ConfigError("--expert sogp is the HDP-HMM switch's regressor: use it with --model hdp")
        return {}
    hdp = None
    if args.model == "hdp":
        from ..hdphmm import HDPConfig

        hdp = HDPConfig(ess=args.hdp_ess)
    return {"model": args.model, "regression": {"hdp": "switch", "roger": "roger"}[args.model], "hdp": hdp,
            "expert": args.expert, "sogp": state_sogp_config(args)}


def config_from_args(args):
    from ..app.experiments import EvalConfig
    from ..learn import TrainSettings
    from ..hmm import HMMConfig
    from ..mifs import MIFSConfig
    from . import stall_window
    from .train import parse_joint_inputs, parse_states

    kw = dict(experiments=tuple(e.strip() for e in args.experiments.split(",") if e.strip()),
              trials_per_position=args.trials_per_position, random_trials=args.random_trials,
              baseline_random_trials=args.baseline_random_trials, state_counts=parse_states(args.states),
              state_random_trials=args.state_random_trials,
              state_trials_per_position=args.state_trials_per_position, pouring_trials=args.pouring_trials,
              pouring_conditions=tuple(c.strip() for c in args.pouring_conditions.split(",") if c.strip()))
    if args.quick:
        kw |= QUICK
    eventual_s = args.eventual_s if args.eventual_s is not None else QUICK_EVENTUAL_S if args.quick \
        else EvalConfig.eventual_s
    return EvalConfig(**kw, max_trial_s=args.max_trial_s, eventual_s=eventual_s, stall_s=stall_window(args),
                      pouring_stall_s=stall_window(args, "--pouring-stall-s"),
                      n_jobs=args.jobs,
                      backend=args.backend, address=args.address, seed=args.seed, sessions=args.keep_sessions,
                      joint_inputs=parse_joint_inputs(args.joint_inputs), end_at_success=args.end_at_success,
                      train=TrainSettings(mifs=MIFSConfig(k=args.k, phi=0.3 if args.k is None and args.phi is None
                                                          else args.phi),
                                          hmm=HMMConfig(n_jobs=args.jobs, criterion=args.criterion), seed=args.seed,
                                          joint_scale_rad=args.joint_scale, **_model_settings(args)))


def run(args) -> int:
    import sys

    from ..errors import ConfigError
    from ..app.experiments import BALL_EXPERIMENTS, evaluate, evaluate_pouring, record_pouring_set, record_training_set
    from ..cli import check_outputs, print_json
    from ..tables import targets_table

    config = config_from_args(args)
    # what is recorded when no sessions are given, checked before the first experiment runs
    # (pouring comes after ball-in-box's half hour)
    if args.demos < 1 and not args.sessions:
        raise ConfigError(f"--demos must be at least 1, got {args.demos}")
    if args.bottles < 1 and "pouring" in config.experiments and not args.pouring_sessions:
        raise ConfigError(f"--bottles must be at least 1, got {args.bottles}")
    check_outputs([args.out], overwrite=args.overwrite)  # before anything is recorded or trained
    say = (lambda *a: None) if args.json else (lambda msg: print(msg, file=sys.stderr, flush=True))
    out, results = Path(args.out), {}
    exp = set(config.experiments)
    if exp & (set(BALL_EXPERIMENTS) - {"mifs"}) or exp == {"mifs"}:  # mifs alone: ball-in-box's Fig. 12 a
        sessions = args.sessions
        if not sessions:
            say(f"recording {args.demos} demonstrations with the scripted teacher into {out / 'sessions'} ...")
            sessions = [str(p) for p in record_training_set(out / "sessions", args.demos, args.seed, args.jobs)[0]]
        results["ball-in-box"] = evaluate(sessions, out, config, say=say)
    if "pouring" in config.experiments:
        sessions = args.pouring_sessions
        if not sessions:
            say(f"recording {args.bottles} bottles of four drinks into {out / 'pouring_sessions'} ...")
            sessions = [str(p) for p in record_pouring_set(out / "pouring_sessions", args.bottles, args.seed,
                                                           args.jobs)[0]]
        results["pouring"] = evaluate_pouring(sessions, out, config, say=say)
    if args.json:
        print_json({task: {k: v for k, v in r.items() if k not in ("trials", "teacher_trials")}
                    for task, r in results.items()})
        return 0
    for task, r in results.items():
        name = "results.md" if task == "ball-in-box" else "results_pouring.md"
        print(f"{task}: {out / name} ({len(r['trials'])} trials in {r['wall_s']:.0f} s)")
        if r["targets"]:
            print(targets_table(r["targets"]))
    return 0
