"""One ball-in-box replay trial, logged at every policy tick: what the policy saw and did.

    python experiments/trace_trial.py POLICY SEED OUT.npz [X Y] [--gmr] [--payload FILE | --replay-seed S] [--max-trial-s S] [--stall-s S]
    python experiments/trace_trial.py teacher SEED OUT.npz [X Y] [--payload FILE | --replay-seed S]

``SEED``: the trial's seed (``forcelfd replay --json`` lists each trial's ``seed`` and
``start_xy``); ``X Y``: the start in the box frame, m (default: the seed's random start, as in
the replay). ``--gmr``: the same policy file run as plain GMR. ``--payload``: an identified
payload file (``forcelfd identify``) instead of identifying it first (about 5 s).
``--replay-seed S``: identify the payload as ``forcelfd replay --seed S`` does (once, with the
replay's seed), so that the trace is the replay's trial: without it the payload is identified
with the trial's own seed, and a payload identified with another seed differs by about 1 g and
10 mN of bias, enough to change a trial's outcome (docs/notes/2026-12-24-trained-position-failures-traced.md).

``POLICY`` ``teacher``: the scripted teacher's trial instead (``forcelfd replay --controller
teacher``), logged every 20 ms of world time by a cycle listener (``Loop.add_cycle_listener``):
``t``, ``q``, ``ball`` and ``Rb`` only, what ``trace_summary.py --passes`` needs.

``OUT.npz`` holds, per policy tick: ``t`` (s, world time), ``q`` (6,), the policy inputs ``x``,
its output ``y``, the joint velocities sent ``dq``, the HMM state weights ``alpha`` (GMRa's
forward variable, GMR's input posterior), ``conf`` (the policy's log density), ``novelty``
(the confidence the hold uses, ``forcelfd.control.InputNovelty``), ``hold`` (the confidence
hold), the ball in the box frame ``ball`` (3,), the box orientation ``Rb`` (3, 3) and the
servo target ``qt``; ``result`` is the trial's JSON. It logs through a tick listener
(``PolicySource.add_tick_listener``). ``trace_summary.py OUT.npz`` prints it.
"""

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from forcelfd.app.replay import ControllerSpec, ReplayConfig, ReplaySession, identify_payload_file

TICK_NS = 20_000_000  # the teacher's log: every 20 ms of world time, the policies' tick


def teacher_trace(cfg: ReplayConfig, seed: int):
    """(session, log, result keys printed) for the scripted teacher's trial: the loop's state
    every ``TICK_NS`` from a cycle listener."""
    sess = ReplaySession(ControllerSpec("teacher"), cfg, seed=seed)
    world, task = sess.world, sess.task
    log = {k: [] for k in ("t", "q", "ball", "Rb")}

    def every_tick(loop, record):
        if world.time_ns % TICK_NS == 0:
            log["t"].append(world.time_ns * 1e-9)
            log["q"].append(world.sample.q.copy())
            log["ball"].append(task.ball_position_box(world).copy())
            log["Rb"].append(task.pose_world_box(world)[0])

    sess.session.loop.add_cycle_listener(every_tick)
    return sess, log, ("start_xy", "outcome", "duration_s")


def policy_trace(cfg: ReplayConfig, seed: int, policy_path: str, gmr: bool):
    """(session, log, result keys printed) for a policy's trial: every policy tick."""
    sess = ReplaySession(ControllerSpec("policy", policy=policy_path, regression="gmr" if gmr else None),
                         cfg, seed=seed)
    src, world, task = sess.source, sess.world, sess.task
    policy = src.controller.policy
    log = {k: [] for k in ("t", "q", "x", "y", "dq", "alpha", "conf", "novelty", "hold", "ball", "Rb", "qt")}

    def logged(source, info):
        log["t"].append(world.time_ns * 1e-9)
        log["q"].append(info.q)
        log["x"].append(info.x)
        log["y"].append(info.y)
        log["dq"].append(info.dq)
        log["alpha"].append(policy.state_weights.copy())
        log["conf"].append(policy.confidence)
        log["novelty"].append(info.confidence)
        log["hold"].append(info.holding)
        log["ball"].append(task.ball_position_box(world).copy())
        log["Rb"].append(task.pose_world_box(world)[0])
        log["qt"].append(info.q_target)

    src.add_tick_listener(logged)
    return sess, log, ("start_xy", "outcome", "duration_s", "low", "holds", "min_confidence")


if __name__ == "__main__":
    a = argparse.ArgumentParser()
    a.add_argument("policy")
    a.add_argument("seed", type=int)
    a.add_argument("out")
    a.add_argument("xy", nargs="*", type=float)
    a.add_argument("--gmr", action="store_true")
    a.add_argument("--payload", default=None)
    a.add_argument("--replay-seed", type=int, default=None)
    a.add_argument("--max-trial-s", type=float, default=15.0)
    a.add_argument("--stall-s", type=float, default=ReplayConfig.stall_s,
                   help="the stall rule's window (ReplayConfig.stall_s; 0: never ends a trial as stalled)")
    args = a.parse_args()
    if len(args.xy) not in (0, 2):
        raise SystemExit("trace_trial.py: give the start as two numbers X Y (m, box frame), or none")
    start = tuple(args.xy) if args.xy else "random"
    payload = args.payload
    if payload is None and args.replay_seed is not None:
        payload = str(identify_payload_file(Path(tempfile.mkdtemp(prefix="trace-payload-")) / "payload.json",
                                            "ball-in-box", args.replay_seed))
    cfg = ReplayConfig(max_trial_s=args.max_trial_s, payload=payload, stall_s=args.stall_s)
    if args.policy == "teacher":
        sess, log, keep = teacher_trace(cfg, args.seed)
    else:
        sess, log, keep = policy_trace(cfg, args.seed, args.policy, args.gmr)
    with sess:
        res = sess.trials([start], [args.seed])[0]
    print(json.dumps({k: v for k, v in res.items() if k in keep}))
    np.savez(args.out, **{k: np.array(v) for k, v in log.items()}, result=json.dumps(res))
