"""Pouring replay drinks, logged at every policy tick: when the policy returns and how much
had left the bottle by then (docs/learning.md, Pouring).

    python experiments/pouring_trace.py POLICY FILL_ML SEED [FILL_ML SEED ...] [--out OUT.npz] [--max-trial-s S]
    python experiments/pouring_trace.py teacher FILL_ML SEED ...      # the scripted teacher, the same drinks

Each ``FILL_ML SEED`` pair is one drink as ``forcelfd replay`` runs it (``--json`` lists each
trial's ``seed``; the bottle is packed from that seed; a negative SEED -i-1 is the seed of
``forcelfd replay --seed 0``'s trial i). Per drink it prints: the tick the
policy's q6 target starts back (the first step below -0.02 rad), what had left the bottle by
then (``left``, ml: in the glass, in the air or spilled), the flow over the 0.2 s before
(ml/s), what left after the decision, the time from the first particle out to the return
(``pour_s``), the change of Fz since the drink's start there (``dFz_at_return_N``, when the
policy has both inputs) and the final poured volume. ``OUT.npz`` holds, per
policy tick and drink ``i``: ``t_i`` (s), ``q6_i``, ``qt6_i`` (the servo target), ``left_i``,
``poured_i``, ``alpha_i`` (GMRa's forward variable) and ``x_i`` (the policy inputs). It logs
through a tick listener (``PolicySource.add_tick_listener``). ``--regression`` replaces the
file's regression (``--gmr``: ``--regression gmr``). POLICY ``teacher``: the scripted teacher
in the policy's place, logged every 20 ms of world time through the loop's cycle listener
(``Loop.add_cycle_listener``; ``qt6`` is the commanded q6, no ``alpha`` or ``x``), so its
return is found by the same rule.
"""

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from forcelfd.app.replay import ControllerSpec, ReplayConfig, ReplaySession, identify_payload_file
from forcelfd.parallel import trial_seed


TEACHER = "teacher"
TICK_NS = 20_000_000  # the teacher's log: every 20 ms of world time, the policies' tick


def trace_teacher(fill: float, seed: int, payload: str, max_trial_s: float = ReplayConfig.max_trial_s) -> dict:
    """One drink of the scripted teacher, as ``forcelfd replay --controller teacher`` runs it,
    logged every 20 ms of world time from the loop's records (``q``, ``q_cmd``)."""
    cfg = ReplayConfig(task="pouring", payload=payload, max_trial_s=max_trial_s)
    sess = ReplaySession(ControllerSpec("teacher"), cfg, seed=seed)
    task, world = sess.task, sess.world
    log = {k: [] for k in ("t", "q6", "qt6", "left", "poured")}

    def logged(loop, rec):
        if world.time_ns % TICK_NS == 0:
            log["t"].append(world.time_ns * 1e-9)
            log["q6"].append(float(rec["q"][5]))
            log["qt6"].append(float(rec["q_cmd"][5]))
            log["left"].append(task.view().left_ml)
            log["poured"].append(task.levels().poured_ml)

    sess.session.loop.add_cycle_listener(logged)
    with sess:
        res = sess.trials([fill], [seed])[0]
    out = {k: np.array(v) for k, v in log.items()}
    out["result"] = res
    return out


def trace(policy_path: str, fill: float, seed: int, payload: str, gmr: bool = False,
          max_trial_s: float = ReplayConfig.max_trial_s, regression: str | None = None) -> dict:
    if policy_path == TEACHER:
        return trace_teacher(fill, seed, payload, max_trial_s)
    cfg = ReplayConfig(task="pouring", payload=payload, max_trial_s=max_trial_s)
    regression = regression or ("gmr" if gmr else None)
    sess = ReplaySession(ControllerSpec("policy", policy=policy_path, regression=regression), cfg, seed=seed)
    src, task = sess.source, sess.task
    policy = src.controller.policy
    log = {k: [] for k in ("t", "q6", "qt6", "left", "poured", "alpha", "x")}

    def logged(source, info):
        log["t"].append(sess.world.time_ns * 1e-9)
        log["q6"].append(info.q[5])
        log["qt6"].append(info.q_target[5])
        log["left"].append(task.view().left_ml)
        log["poured"].append(task.levels().poured_ml)
        log["alpha"].append(policy.state_weights.copy())
        log["x"].append(info.x)

    src.add_tick_listener(logged)
    with sess:
        res = sess.trials([fill], [seed])[0]
    out = {k: np.array(v) for k, v in log.items()}
    out["result"] = res
    names = policy.input_names
    if "Fz" in names and "Fz@start" in names:  # the change of Fz since the drink's start
        out["dfz"] = out["x"][:, names.index("Fz")] - out["x"][:, names.index("Fz@start")]
    return out


def return_at(t, q6_cmd, left) -> tuple[int, dict]:
    """The sample the commanded q6 starts back (its first step below -0.02 rad; the last sample
    if it never does) and, there: what had left the bottle, the flow over the 0.2 s before,
    what left after, and ``pour_s``, the time from the first particle out to the return.
    ``t`` (s), ``q6_cmd`` (rad), ``left`` (ml): (T,) each, one per tick."""
    t, q6_cmd, left = (np.asarray(a, dtype=float) for a in (t, q6_cmd, left))
    back = np.flatnonzero(np.diff(q6_cmd, prepend=q6_cmd[0]) < -0.02)
    k = int(back[0]) if back.size else len(t) - 1
    j = int(np.searchsorted(t, t[k] - 0.2))
    flow = (left[k] - left[j]) / max(t[k] - t[j], 1e-9)
    first = int(np.argmax(left > 0)) if np.any(left > 0) else k
    return k, {"left_at_return_ml": round(float(left[k]), 1), "flow_ml_s": round(float(flow), 1),
               "after_ml": round(float(left[-1] - left[k]), 1), "pour_s": round(float(t[k] - t[first]), 2)}


def summary(d: dict) -> dict:
    k, at = return_at(d["t"], d["qt6"], d["left"])
    r = d["result"]
    dfz = {"dFz_at_return_N": round(float(d["dfz"][k]), 2)} if "dfz" in d else {}
    return {"fill_ml": r["fill_ml"], "return_s": round(float(d["t"][k]), 3), "q6_at_return": round(float(d["q6"][k]), 3),
            **at, **dfz, "poured_ml": r["poured_ml"], "outcome": r["outcome"]}


if __name__ == "__main__":
    a = argparse.ArgumentParser()
    a.add_argument("policy")
    a.add_argument("pairs", nargs="+", type=float)
    a.add_argument("--out", default=None)
    a.add_argument("--gmr", action="store_true", help="--regression gmr")
    a.add_argument("--regression", choices=("gmra", "gmr", "switch", "roger"), default=None,
                   help="replace the policy file's regression")
    a.add_argument("--payload", default=None, help="an identified payload file (default: identify once, seed 0)")
    a.add_argument("--max-trial-s", type=float, default=ReplayConfig.max_trial_s)
    args = a.parse_args()
    if len(args.pairs) % 2:
        raise SystemExit("pouring_trace.py: give FILL_ML SEED pairs")
    payload = args.payload or str(identify_payload_file(Path(tempfile.mkdtemp()) / "payload.json", "pouring", 0))
    saved = {}
    for i in range(0, len(args.pairs), 2):
        seed = int(args.pairs[i + 1])
        seed = trial_seed(0, "replay", -seed - 1) if seed < 0 else seed
        d = trace(args.policy, args.pairs[i], seed, payload, args.gmr, args.max_trial_s, args.regression)
        print(json.dumps(summary(d)), flush=True)
        for k, v in d.items():
            if k != "result":
                saved[f"{k}_{i // 2}"] = v
    if args.out:
        np.savez(args.out, **saved)
