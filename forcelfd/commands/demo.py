"""``forcelfd demo``: the whole pipeline on the simulated default, end to end (the arguments;
:mod:`forcelfd.app.demo` runs it).

    forcelfd demo                       # ball-in-box, the paper's configuration: 40 demonstrations, train, replay
    forcelfd demo --random-demos 20 --k 6 --joint-inputs 4,6   # the extensions: mixed starts, all inputs, tilt
    forcelfd demo --out demo/ --jobs 2 --random-trials 20
    forcelfd demo --task pouring        # three bottles of four drinks, train, pour, summary

1. teach: the scripted teacher records 40 demonstrations through the 1 kHz teleoperation
   loop on the simulated CAN devices and MuJoCo arm, in ``--jobs`` session files recorded in
   parallel: the paper's set, four from each of the ten initial positions (``--random-demos
   N``: the last N from random starts instead);
2. learn, as the paper does: MIFS-U ranks the six wrench inputs (robot base axes) and keeps
   them while zeta >= 0.3 (``--k K``: exactly K), the wrench alone (``--joint-inputs 4,6``:
   the box's pitch and roll beside it), the HMM's size by BIC with the effective sample size
   (``forcelfd.learn.DEFAULT_CRITERION``), GMRa;
3. reproduce: the policy (and plain GMR on the same HMM) in the teacher's place from every
   trained position and from random starts, beside the hand-coded and random controllers;
4. a summary table on stdout, and ``report.md`` / ``results.json`` in ``--out``.

``--task pouring``: the teacher pours ``--bottles`` full bottles of four 100 ml drinks each
(one session file per bottle), the pouring policy is trained on them (MIFS-U inputs plus the
joint positions, HMM by BIC, GMRa), and it pours ``--pour-trials`` drinks from every trained
fill level, from the midpoints between them (interpolation) and below the lowest
(extrapolation); the summary gives the poured volume per drink and the share within
100 +/- 15 ml (:func:`forcelfd.app.experiments.evaluate_pouring` does the learning and pouring).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import ConfigError
from . import add_jobs_argument, refuse_given

HELP = "run the whole pipeline (teach, learn, reproduce) on the simulated default"

from ..app.demo import DEFAULT_PHI


def add_arguments(p) -> None:
    from .train import add_end_at_success_argument, add_joint_inputs_argument

    p.add_argument("--task", default="ball-in-box", choices=["ball-in-box", "pouring"],
                   help="task (default ball-in-box)")
    p.add_argument("--out", default="demo", help="folder for sessions, policy and report (default demo/: a new "
                                                "or empty folder, unless --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="write into a folder that holds files, replacing the "
                                                          "previous run's")
    p.add_argument("--demos", type=int, default=BALL_OPTIONS["demos"], help="demonstrations to record (default 40: 4 per position, the paper's)")
    p.add_argument("--positions", default=BALL_OPTIONS["positions"], help="trained initial positions (default 1-10)")
    p.add_argument("--random-demos", type=int, default=BALL_OPTIONS["random_demos"],
                   help="of --demos, how many start from random positions (default 0: the paper's set; the rest "
                        "are split over --positions)")
    sel = p.add_mutually_exclusive_group()
    sel.add_argument("--k", type=int, default=None,
                     help="keep exactly K of the six wrench inputs, in MIFS-U's order")
    sel.add_argument("--phi", type=float, default=None,
                     help="keep inputs while MIFS-U's zeta >= PHI (default 0.3, the paper's rule)")
    add_joint_inputs_argument(p, BALL_OPTIONS["joint_inputs"])
    add_end_at_success_argument(p)
    p.add_argument("--random-trials", type=int, default=BALL_OPTIONS["random_trials"], help="random starts for GMRa, GMR and the teacher (10)")
    p.add_argument("--max-trial-s", type=float, default=BALL_OPTIONS["max_trial_s"], help="time limit of a trial (default 20 s)")
    p.add_argument("--states", default="2-10", help="HMM sizes for the BIC sweep (default 2-10)")
    add_jobs_argument(p, 2, "parallel processes")
    p.add_argument("--bottles", type=int, default=POUR_OPTIONS["bottles"], help="pouring: full bottles the teacher pours (default 3)")
    p.add_argument("--pour-trials", type=int, default=POUR_OPTIONS["pour_trials"],
                   help="pouring: drinks the policy pours per fill level (default 1)")
    p.add_argument("--conditions", default=POUR_OPTIONS["conditions"],
                   help="pouring: fill levels to pour from: trained, interpolated (between trained levels), "
                        "extrapolated (below the lowest); default all three")


# each task's own options and their defaults (add_arguments'): one given to the other task is
# refused, not ignored
BALL_OPTIONS = {"demos": 40, "positions": "1-10", "random_demos": 0, "k": None, "phi": None, "joint_inputs": "none",
                "random_trials": 10, "max_trial_s": 20.0, "end_at_success": None}
POUR_OPTIONS = {"bottles": 3, "pour_trials": 1, "conditions": "trained,interpolated,extrapolated"}


def refuse_other_task_options(args) -> None:
    """ConfigError naming the first option of the other task that differs from its default."""
    refuse_given(args, BALL_OPTIONS if args.task == "pouring" else POUR_OPTIONS,
                 f"does not apply to the {args.task} demo; leave it out")


def run(args) -> int:
    from ..cli import check_outputs, print_json
    from .train import parse_states

    say = (lambda *a: None) if args.json else (lambda msg: print(msg, file=sys.stderr, flush=True))
    refuse_other_task_options(args)
    states = parse_states(args.states)
    check_outputs([args.out], overwrite=args.overwrite)
    res = _run_pouring(args, say, states) if args.task == "pouring" else _run_ball_in_box(args, say, states)
    if args.json:
        print_json({k: v for k, v in res.items() if k != "trials"})
    else:
        print(res["text"])
    return 0


def _run_ball_in_box(args, say, states) -> dict:
    from .replay import parse_positions

    positions = parse_positions(args.positions)
    if positions == ["random"]:
        raise ConfigError("--positions names the trained positions: 1-10 or a list such as 3,4")
    random_demos, mifs = learning_choices(args)
    if args.random_trials < 0:
        raise ConfigError(f"--random-trials must be >= 0, got {args.random_trials}")
    from ..dataset import DatasetConfig
    from .train import parse_joint_inputs

    dataset = DatasetConfig(task="ball-in-box", joint_inputs=parse_joint_inputs(args.joint_inputs),
                            end_at_success=args.end_at_success)  # checked before teaching
    from ..app.demo import run_demo

    return run_demo(Path(args.out), args.demos, positions, args.random_trials, args.max_trial_s, args.jobs,
                    args.seed, say, states, random_demos, mifs, dataset)


def learning_choices(args) -> tuple:
    """(random demonstrations, MIFSConfig) from the ball-in-box arguments: by default the
    paper's (no random starts, zeta >= 0.3); ConfigError (before teaching) when wrong."""
    from ..mifs import MIFSConfig

    random_demos = args.random_demos
    if not 0 <= random_demos <= args.demos:
        raise ConfigError(f"--random-demos must be between 0 and --demos ({args.demos}), got {random_demos}")
    mifs = MIFSConfig(k=args.k) if args.k is not None else MIFSConfig(phi=DEFAULT_PHI if args.phi is None else args.phi)
    return random_demos, mifs


def _run_pouring(args, say, states) -> dict:
    if args.bottles < 1:
        raise ConfigError(f"--bottles must be >= 1, got {args.bottles}")
    if args.pour_trials < 1:
        raise ConfigError(f"--pour-trials must be >= 1, got {args.pour_trials}")
    conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    from ..app.demo import run_pouring_demo

    return run_pouring_demo(Path(args.out), args.bottles, args.pour_trials, args.jobs, args.seed, say, states,
                            conditions)
