"""``forcelfd demo``: the whole pipeline on the simulated default, end to end.

    forcelfd demo                       # ball-in-box: 40 demonstrations, train, replay, summary
    forcelfd demo --out demo/ --jobs 2 --random-trials 20

1. teach: the scripted teacher records the paper's training set (four demonstrations from
   each of the ten initial positions) through the 1 kHz teleoperation loop on the simulated
   CAN devices and MuJoCo arm, in ``--jobs`` session files recorded in parallel;
2. learn: MIFS-U input selection (phi = 0.3), HMM chosen by BIC, GMRa policy;
3. reproduce: the policy (and plain GMR on the same HMM) in the teacher's place from every
   trained position and from random starts, beside the hand-coded and random controllers;
4. a summary table on stdout, and ``report.md`` / ``results.json`` in ``--out``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..errors import ConfigError

HELP = "run the whole pipeline (teach, learn, reproduce) on the simulated default"

ORDER = ("teacher", "GMRa", "GMR", "hand-coded", "random")


def add_arguments(p) -> None:
    p.add_argument("--task", default="ball-in-box", choices=["ball-in-box"], help="task (ball-in-box)")
    p.add_argument("--out", default="demo", help="folder for sessions, policy and report (default demo/)")
    p.add_argument("--demos", type=int, default=40, help="demonstrations to record (default 40: 4 per position)")
    p.add_argument("--positions", default="1-10", help="trained initial positions (default 1-10)")
    p.add_argument("--random-trials", type=int, default=10, help="random starts for GMRa, GMR and the teacher (10)")
    p.add_argument("--max-trial-s", type=float, default=20.0, help="time limit of a trial (default 20 s)")
    p.add_argument("--states", default="2-10", help="HMM sizes for the BIC sweep (default 2-10)")
    p.add_argument("--jobs", type=int, default=2, help="parallel processes (default 2)")


def run(args) -> int:
    from ..cli import print_json
    from .replay import parse_positions
    from .train import parse_states

    positions = parse_positions(args.positions)
    if positions == ["random"]:
        raise ConfigError("--positions names the trained positions: 1-10 or a list such as 3,4")
    if args.random_trials < 0:
        raise ConfigError(f"--random-trials must be >= 0, got {args.random_trials}")
    say = (lambda *a: None) if args.json else (lambda msg: print(msg, file=sys.stderr, flush=True))
    res = run_demo(Path(args.out), args.demos, positions, args.random_trials, args.max_trial_s, args.jobs,
                   args.seed, say, parse_states(args.states))
    if args.json:
        print_json({k: v for k, v in res.items() if k != "trials"})
    else:
        print(res["text"])
    return 0


def run_demo(out: Path, n_demos: int, positions: list, random_trials: int, max_trial_s: float, jobs: int,
             seed: int, say, states: tuple = tuple(range(2, 11))) -> dict:
    """Teach, learn, reproduce; returns the results (``text``: the summary) and writes them."""
    import json

    from ..commands.train import TrainSettings
    from ..dataset import load_sessions
    from ..evaluate import EvalConfig, controllers, record_training_set, run_parallel, summarize, train_policy, \
        trial_specs
    from ..hmm import HMMConfig
    from ..report import write_report

    t = {"start": time.perf_counter()}
    say(f"1/3 teach: {n_demos} demonstrations with the scripted teacher ({jobs} session files in parallel) ...")
    files, teacher = record_training_set(out / "sessions", n_demos, seed, jobs, positions, max_trial_s)
    t["teach"] = time.perf_counter()
    say("2/3 learn: MIFS-U, HMM by BIC, GMRa ...")
    trained = train_policy(load_sessions(files), TrainSettings(hmm=HMMConfig(n_jobs=jobs), states=states, seed=seed),
                           out / "policy.json")
    write_report(trained, out / "training")
    t["learn"] = time.perf_counter()
    from ..replay import identify_payload_file

    cfg = EvalConfig(max_trial_s=max_trial_s, n_jobs=jobs, seed=seed,
                     payload=str(identify_payload_file(out / "payload.json", "ball-in-box", seed)))
    ctrl = controllers(out / "policy.json")
    specs = [s for name in ORDER[1:] for s in trial_specs(ctrl[name], positions, 1, cfg, out / "trials", "positions")]
    for name in ORDER[:3]:
        specs += trial_specs(ctrl[name], ["random"], random_trials, cfg, out / "trials", "random")
    say(f"3/3 reproduce: {len(specs)} trials in the teleop loop ({jobs} workers) ...")
    trials = run_parallel(specs, jobs, label="replay trials")
    t["reproduce"] = time.perf_counter()
    for r in teacher:
        r["experiment"] = "positions"
    rows = summarize(teacher + trials, keys=("controller", "experiment"))
    res = {"training": {"selected": trained.mifs.selected_names, "states": trained.bic.best.n_states,
                        "bic_states": trained.bic.states, "demos": len(trained.dataset.demos),
                        "samples": trained.dataset.n_samples},
           "timings_s": {k: round(t[k] - t[p], 1) for p, k in zip(("start", "teach", "learn"),
                                                                   ("teach", "learn", "reproduce"))},
           "summary": rows, "trials": teacher + trials}
    res["timings_s"]["total"] = round(t["reproduce"] - t["start"], 1)
    res["text"] = summary_text(res, out)
    (out / "results.json").write_text(json.dumps(res, indent=1, default=str) + "\n")
    (out / "report.md").write_text("# forcelfd demo\n\n```\n" + res["text"] + "\n```\n\n"
                                   "Training report: [training/report.md](training/report.md)\n")
    return res


def summary_text(res: dict, out: Path) -> str:
    """The table printed at the end: selected inputs, states, success and times per controller."""
    tr, tm = res["training"], res["timings_s"]
    by = {(r["controller"], r["experiment"]): r for r in res["summary"]}
    lines = [f"forcelfd demo: ball-in-box, {tr['demos']} demonstrations ({tr['samples']} samples at 50 Hz)",
             f"  MIFS-U selected inputs: {', '.join(tr['selected'])}   (paper: Tx, Ty, Fx in the robot frame)",
             f"  BIC chose {tr['states']} HMM states from {tr['bic_states'][0]}-{tr['bic_states'][-1]}   (paper: 5)",
             "",
             f"  {'controller':<11} {'trained positions':>28} {'random starts':>28}",
             f"  {'':<11} {'success':>10} {'time (s)':>17} {'success':>10} {'time (s)':>17}"]
    for name in ORDER:
        cells = [_cell(by.get((name, e))) for e in ("positions", "random")]
        lines.append(f"  {name:<11} {cells[0]} {cells[1]}")
    lines += ["", "  time: mean +/- std of the successful trials, from the start to the ball leaving the box",
              f"  took {tm['total']:.0f} s: teach {tm['teach']:.0f} s, learn {tm['learn']:.0f} s, "
              f"reproduce {tm['reproduce']:.0f} s   report: {out / 'report.md'}"]
    return "\n".join(lines)


def _cell(row) -> str:
    if row is None:
        return f"{'-':>10} {'':>17}"
    ok = f"{round(row['success'] * row['n'])}/{row['n']}"
    time_s = "-" if row["mean_s"] is None else f"{row['mean_s']:.2f}" + (
        f" +/- {row['std_s']:.2f}" if row["std_s"] is not None else "")
    return f"{ok:>10} {time_s:>17}"
