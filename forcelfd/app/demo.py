"""The demo (``forcelfd demo``): teach, learn and reproduce on the simulated default, and the
summary it prints.  :func:`run_demo` (ball-in-box), :func:`run_pouring_demo` (pouring); both
write ``results.json`` and ``report.md`` into their folder.  The command's arguments are
:mod:`forcelfd.commands.demo`'s."""

from __future__ import annotations

import time
from pathlib import Path

ORDER = ("teacher", "GMRa", "GMR", "hand-coded", "random")
DEFAULT_PHI = 0.3  # the paper's MIFS-U rule (the demo's default: the paper's configuration)
JOINT_SCALE_RAD = 0.01  # smallest scale of a joint input (--joint-inputs): the tilts span a few hundredths of a rad


def run_pouring_demo(out: Path, bottles: int, trials: int, jobs: int, seed: int, say,
                     states: tuple = tuple(range(2, 11)), conditions=None) -> dict:
    """Teach (``bottles`` x 4 drinks), learn and pour (from the fill levels of ``conditions``,
    default all); returns the results (``text``: the summary) and writes ``report.md``,
    ``results.json`` and the evaluation's pouring files."""
    from ..hmm import HMMConfig
    from ..learn import DEFAULT_CRITERION, TrainSettings
    from .experiments import POUR_CONDITIONS, EvalConfig, evaluate_pouring, record_pouring_set

    # built (and so checked) before teaching
    cfg = EvalConfig(experiments=("pouring",), pouring_trials=trials, n_jobs=jobs, seed=seed, sessions="failures",
                     pouring_conditions=tuple(conditions or POUR_CONDITIONS),
                     train=TrainSettings(hmm=HMMConfig(n_jobs=jobs, criterion=DEFAULT_CRITERION), states=states,
                                         seed=seed))
    t = {"start": time.perf_counter()}
    say(f"1/3 teach: {bottles} bottle(s) of four drinks with the scripted teacher ...")
    files, teacher = record_pouring_set(out / "sessions", bottles, seed, jobs)
    t["teach"] = time.perf_counter()
    say("2/3 learn and 3/3 pour: MIFS-U, HMM by BIC, GMRa, then drinks from trained, "
        "interpolated and extrapolated fill levels ...")
    ev = evaluate_pouring(files, out, cfg, say=say)
    t["end"] = time.perf_counter()
    tr = ev["training"]
    teacher_ml = [float(r["poured_ml"]) for r in teacher]
    res = {"task": "pouring",
           "training": {"selected": tr["selected"], "states": tr["best_states"], "demos": tr["demos"],
                        "samples": tr["samples"]},
           "teacher": {"n": len(teacher_ml), "poured_ml": [round(v, 1) for v in teacher_ml],
                       "within": sum(abs(v - 100.0) <= 15.0 for v in teacher_ml) / max(1, len(teacher_ml))},
           "summary": ev["summary"], "targets": ev["targets"], "trials": ev["trials"],
           "timings_s": {"teach": round(t["teach"] - t["start"], 1), "learn_and_pour": round(t["end"] - t["teach"], 1),
                         "total": round(t["end"] - t["start"], 1)}}
    res["text"] = pouring_summary_text(res, out)
    return _write(out, res, "forcelfd demo --task pouring", "Pouring results: [results_pouring.md](results_pouring.md)")


def _write(out: Path, res: dict, title: str, link: str) -> dict:
    """``results.json`` and ``report.md`` (the summary text and a link) into ``out``."""
    import json

    from ..provenance import run_versions

    res["versions"] = run_versions()
    (out / "results.json").write_text(json.dumps(res, indent=1, default=str) + "\n")
    (out / "report.md").write_text(f"# {title}\n\n```\n" + res["text"] + "\n```\n\n" + link + "\n")
    return res


def pouring_summary_text(res: dict, out: Path) -> str:
    """The pouring table: selected inputs, states, poured ml per drink by fill level."""
    tr, tm, te = res["training"], res["timings_s"], res["teacher"]
    lines = [f"forcelfd demo: pouring, {tr['demos']} drinks ({tr['samples']} samples at 50 Hz)",
             f"  MIFS-U selected inputs: {', '.join(tr['selected'])} (+ q1-q6)   (paper: Tx, Fz)",
             f"  BIC chose {tr['states']} HMM states   (paper: 5)",
             f"  teacher: {round(te['within'] * te['n'])}/{te['n']} drinks within 100 +/- 15 ml, "
             + ("" if not te["poured_ml"] else f"{min(te['poured_ml']):.0f}-{max(te['poured_ml']):.0f} ml"),
             "",
             f"  {'GMRa':<13} {'fill (ml)':>9} {'poured (ml)':>22} {'within +/-15':>13} {'back at start':>14}"
             f" {'both':>5}  outcomes"]
    for r in sorted(res["summary"], key=lambda r: (("trained", "interpolated", "extrapolated").index(r["condition"]),
                                                    -r["fill_ml"])):
        ok = f"{round(r['within'] * r['n'])}/{r['n']}"
        back = f"{round(r['returned'] * r['n'])}/{r['n']}"
        both = f"{round(r['success'] * r['n'])}/{r['n']}"
        lines.append(f"  {r['condition']:<13} {r['fill_ml']:>9.0f} {', '.join(f'{v:.0f}' for v in r['poured_ml']):>22} "
                     f"{ok:>13} {back:>14} {both:>5}  " + ", ".join(f"{k} {v}" for k, v in r["outcomes"].items()))
    for tg in res["targets"]:
        if tg["met"] is not None:
            lines.append(f"  target: {tg['target']} >= 90 %: measured "
                         + ("-" if tg["measured"] is None else f"{tg['measured'] * 100:.0f} %")
                         + (" (met)" if tg["met"] else " (NOT met)"))
    lines += ["", f"  took {tm['total']:.0f} s: teach {tm['teach']:.0f} s, learn and pour {tm['learn_and_pour']:.0f} s"
              f"   report: {out / 'report.md'}"]
    return "\n".join(lines)


def run_demo(out: Path, n_demos: int, positions: list, random_trials: int, max_trial_s: float, jobs: int,
             seed: int, say, states: tuple = tuple(range(2, 11)), random_demos: int = 0, mifs=None,
             dataset=None) -> dict:
    """Teach, learn, reproduce; returns the results (``text``: the summary) and writes them.
    ``mifs``: the :class:`forcelfd.mifs.MIFSConfig` (default: the paper's zeta >= 0.3); ``dataset``:
    the :class:`forcelfd.dataset.DatasetConfig` (default: the wrench alone)."""
    from .experiments import EvalConfig, controllers, record_training_set, train_policy, trial_specs
    from .replay import ReplayConfig, run_trial
    from ..dataset import DatasetConfig, load_sessions
    from ..hmm import HMMConfig
    from ..learn import DEFAULT_CRITERION, TrainSettings
    from ..mifs import MIFSConfig
    from ..parallel import run_parallel
    from ..report import write_report
    from ..stats import summarize
    from ..task import training_schedule

    t = {"start": time.perf_counter()}
    say(f"1/3 teach: {n_demos} demonstrations with the scripted teacher ({jobs} session files in parallel) ...")
    schedule = training_schedule(n_demos, positions, random_demos)
    files, teacher = record_training_set(out / "sessions", len(schedule), seed, jobs, schedule, max_trial_s)
    t["teach"] = time.perf_counter()
    say("2/3 learn: MIFS-U, HMM by BIC, GMRa ...")
    mifs = mifs or MIFSConfig(phi=DEFAULT_PHI)
    dataset = dataset or DatasetConfig(task="ball-in-box")
    trained = train_policy(load_sessions(files, dataset),
                           TrainSettings(mifs=mifs, hmm=HMMConfig(n_jobs=jobs, criterion=DEFAULT_CRITERION),
                                         states=states, seed=seed,
                                         joint_scale_rad=JOINT_SCALE_RAD),
                           out / "policy.json")
    write_report(trained, out / "training")
    t["learn"] = time.perf_counter()
    from .replay import identify_payload_file

    cfg = EvalConfig(max_trial_s=max_trial_s, eventual_s=max_trial_s, n_jobs=jobs, seed=seed,  # one limit,
                     stall_s=ReplayConfig.stall_s,  # and the replay's stall rule: the demo scores as `forcelfd replay`
                     payload=str(identify_payload_file(out / "payload.json", "ball-in-box", seed)))
    ctrl = controllers(out / "policy.json")
    specs = [s for name in ORDER[1:] for s in trial_specs(ctrl[name], positions, 1, cfg, out / "trials", "positions")]
    for name in ORDER[:3]:
        specs += trial_specs(ctrl[name], ["random"], random_trials, cfg, out / "trials", "random")
    say(f"3/3 reproduce: {len(specs)} trials in the teleop loop ({jobs} workers) ...")
    trials = run_parallel(run_trial, specs, jobs, label="replay trials")
    t["reproduce"] = time.perf_counter()
    for r in teacher:
        r["experiment"] = "random" if r["start"] == "random" else "positions"
    rows = summarize(teacher + trials, keys=("controller", "experiment"))
    res = {"training": {"selected": trained.mifs.selected_names, "joint_inputs": list(trained.dataset.state_names),
                        "states": trained.bic.best.n_states,
                        "bic_states": trained.bic.states, "demos": len(trained.dataset.demos),
                        "choices": trained.bic.choices, "tau": round(float(trained.bic.tau), 1),
                        "samples": trained.dataset.n_samples},
           "timings_s": {k: round(t[k] - t[p], 1) for p, k in zip(("start", "teach", "learn"),
                                                                   ("teach", "learn", "reproduce"))},
           "summary": rows, "trials": teacher + trials}
    res["timings_s"]["total"] = round(t["reproduce"] - t["start"], 1)
    res["text"] = summary_text(res, out)
    return _write(out, res, "forcelfd demo", "Training report: [training/report.md](training/report.md)")


def summary_text(res: dict, out: Path) -> str:
    """The table printed at the end: selected inputs, states, success and times per controller."""
    tr, tm = res["training"], res["timings_s"]
    by = {(r["controller"], r["experiment"]): r for r in res["summary"]}
    lines = [f"forcelfd demo: ball-in-box, {tr['demos']} demonstrations ({tr['samples']} samples at 50 Hz)",
             f"  MIFS-U selected inputs: {', '.join(tr['selected'])}   (paper: Tx, Ty, Fx; robot base axes)",
             *([f"  joint inputs beside them: {', '.join(tr['joint_inputs'])}   (the box's pitch and roll; paper: none)"]
               if tr.get("joint_inputs") else []),
             f"  BIC with T/tau chose {tr['states']} HMM states from {tr['bic_states'][0]}-{tr['bic_states'][-1]}   "
             f"(paper: 5; tau {tr['tau']} ticks; plain BIC: {tr['choices']['bic']})",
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
