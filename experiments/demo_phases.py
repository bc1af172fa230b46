"""The scripted teacher's phases over a ball-in-box recording: when it goes back to the wall.

    python experiments/demo_phases.py SEED [--demos 40] [--check FILE.mcap] [--json]

Records ``forcelfd teleop --demos N --seed SEED`` again on the simulated clock (the same
session: ``--check`` compares every cycle record with the file ``forcelfd teleop`` wrote and
says whether they are the same) with a cycle listener (``Loop.add_cycle_listener``) that reads,
every 10 ms of world time, the teacher's phase (``BallInBoxTeacher.phase``: ``to_wall``,
``along_wall``, ``done``) and the ball in the box frame.

Per demonstration: its start, duration and each phase change with its time, the ball's gap to
the hole wall (``BallInBoxTeacher.wall_x_m`` less the ball's x) and its speed then.  Summed over
the recording: the **returns** (``along_wall`` back to ``to_wall``: the ball more than
``leave_margin_m`` off the hole wall after the teacher had it there), how many demonstrations
have one and from which positions, and when they come.  Issue 21's four-state policies
(docs/notes/2026-12-25-four-state-cycles.md) have a hold state with a way back to the start
state inside the demonstrations; this says whether the teacher's motion there is a return.
"""

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from forcelfd.cli import script_errors

EVERY_NS = 10_000_000  # the log's period: 10 ms of world time


def record(seed: int, demos: int, out: Path, policy_path: str | None = None):
    """The recording with the teacher's phase and the ball every ``EVERY_NS``; with a policy,
    also its forward variable over the demonstrations' inputs at its tick (``ticks``)."""
    from forcelfd.app.teach import TeachConfig, TeachSession
    from forcelfd.policy import Policy

    session = TeachSession(TeachConfig(task="ball-in-box", seed=seed), out=out)
    runner, world = session.runner, session.world
    teacher, task = runner.teacher, runner.task
    R = session.pipeline.R_world_sensor
    policy = Policy.load(policy_path, task="ball-in-box") if policy_path else None
    every_tick = int(round(1000 / policy.rate_hz)) if policy else 0
    log, ticks, state = [], [], {"demo": None, "k": 0}

    def every(loop, rec):
        if loop.demo < 0:
            return
        if policy is not None and state["demo"] != loop.demo:  # a demonstration's first cycle: the policy from its start
            state["demo"], state["k"] = loop.demo, 0
            policy.reset()
        tick = policy is not None and state["k"] % every_tick == 0
        logged = world.time_ns % EVERY_NS == 0
        b = task.ball_position_box(world) if tick or logged else None
        if policy is not None:
            if tick:  # what a replay's policy would read now
                q = np.array(rec["q"], dtype=float)
                policy.step(policy.inputs_from(wrench_ext=np.array(rec["wrench_ext"], dtype=float), q=q,
                                               R_world_sensor=R(q)))
                w = policy.state_weights
                ticks.append((int(loop.demo), world.time_ns * 1e-9, int(np.argmax(w)), float(w.max()), teacher.phase,
                              float(b[0]), float(b[1]), float(rec["dq_cmd"][5]), float(teacher.tilt[1]),
                              float(teacher.omega[1])))
            state["k"] += 1
        if logged:
            log.append((int(loop.demo), world.time_ns * 1e-9, teacher.phase, float(b[0]), float(b[1])))

    session.loop.add_cycle_listener(every)
    try:
        session.record(demos)
        results = list(session.results)
    finally:
        session.close()
    return log, results, teacher.wall_x_m, teacher.strategy.leave_margin_m, ticks


def transitions(ticks, wall_x: float, results) -> dict:
    """The forward variable's most likely state per tick: each state's share of the ticks and
    the mean commanded dq6 there, and every change of state with the teacher's phase, the ball's
    gap to the hole wall, the hand's roll and roll rate then (the start state: the most likely
    state at most demonstrations' first tick)."""
    position = {r["demo"]: r["initial_position"] for r in results}
    states = sorted({t[2] for t in ticks})
    first = [t[2] for k, t in enumerate(ticks) if k == 0 or ticks[k - 1][0] != t[0]]
    start = max(set(first), key=first.count)
    per_state = {}
    for s in states:
        rows = [t for t in ticks if t[2] == s]
        per_state[str(s)] = {"ticks": len(rows), "dq6_cmd_mean": round(float(np.mean([t[7] for t in rows])), 4),
                             "phases": {p: sum(t[4] == p for t in rows) for p in sorted({t[4] for t in rows})},
                             "gap_mm_median": round(float(np.median([(wall_x - t[5]) * 1e3 for t in rows])), 1)}
    changes = []
    for a, b in zip(ticks, ticks[1:]):
        if a[0] == b[0] and a[2] != b[2]:
            changes.append({"demo": b[0], "position": position.get(b[0]), "t_s": round(b[1], 2), "from": a[2],
                            "to": b[2], "phase": b[4], "gap_mm": round((wall_x - b[5]) * 1e3, 1),
                            "y_mm": round(b[6] * 1e3, 1), "roll_rad": round(b[8], 4), "roll_rate": round(b[9], 4)})
    return {"start_state": start, "states": per_state, "changes": changes}


def phases(log, results, wall_x: float) -> list[dict]:
    """Per demonstration: the phase changes (time into the demonstration, gap, speed)."""
    out, by_demo = [], {}
    for row in log:
        by_demo.setdefault(row[0], []).append(row)
    for r in results:
        rows = by_demo.get(r["demo"], [])
        if not rows:
            continue
        t0 = rows[0][1]
        changes, prev = [], None
        for k, (_, t, phase, x, y) in enumerate(rows):
            if phase != prev:
                j = max(k - 1, 0)
                dt = t - rows[j][1]
                vx = (x - rows[j][3]) / dt if dt > 0 else 0.0
                vy = (y - rows[j][4]) / dt if dt > 0 else 0.0
                changes.append({"t_s": round(t - t0, 2), "phase": phase, "gap_mm": round((wall_x - x) * 1e3, 1),
                                "y_mm": round(y * 1e3, 1), "speed_mm_s": round(float(np.hypot(vx, vy)) * 1e3, 1),
                                "vx_mm_s": round(vx * 1e3, 1)})
                prev = phase
        out.append({"demo": r["demo"], "position": r["initial_position"], "duration_s": r["duration_s"],
                    "success": r["success"], "changes": changes})
    return out


def summary(per_demo: list[dict]) -> dict:
    returns = [(d, c) for d in per_demo for a, c in zip(d["changes"], d["changes"][1:])
               if a["phase"] == "along_wall" and c["phase"] == "to_wall"]
    with_return = {d["demo"]: d["position"] for d, _ in returns}
    return {"demonstrations": len(per_demo), "returns": len(returns),
            "demonstrations_with_a_return": len(with_return),
            "positions_with_a_return": sorted(set(with_return.values())),
            "return_t_s": [c["t_s"] for _, c in returns],
            "return_vx_mm_s": [c["vx_mm_s"] for _, c in returns]}


def same_records(a: Path, b: Path) -> bool:
    from forcelfd.session import SessionReader

    ra, rb = SessionReader(a), SessionReader(b)
    if len(ra.demos) != len(rb.demos):
        return False
    return all(np.array_equal(x.records, y.records) for x, y in zip(ra.demos, rb.demos))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("seed", type=int, help="the recording's --seed")
    ap.add_argument("--demos", type=int, default=40)
    ap.add_argument("--check", help="the recording forcelfd teleop wrote with this seed: are the records the same?")
    ap.add_argument("--policy", help="a ball-in-box policy file: its forward variable over the demonstrations too")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.demos < 1:
        ap.error("--demos must be at least 1")
    if a.check is not None and not Path(a.check).is_file():
        ap.error(f"--check {a.check}: no such file")
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "again.mcap"
        log, results, wall_x, leave, ticks = record(a.seed, a.demos, out, a.policy)
        same = same_records(Path(a.check), out) if a.check else None
    per_demo = phases(log, results, wall_x)
    res = {"seed": a.seed, "leave_margin_mm": leave * 1e3, "same_records_as_check": same,
           "summary": summary(per_demo), "per_demo": per_demo}
    if a.policy:
        res["forward_variable"] = transitions(ticks, wall_x, results)
    if a.json:
        print(json.dumps(res))
        return
    s = res["summary"]
    print(f"seed {a.seed}: {s['returns']} returns to the wall in {s['demonstrations_with_a_return']} of "
          f"{s['demonstrations']} demonstrations (positions {s['positions_with_a_return']}); same records as "
          f"--check: {same}")
    if a.policy:
        fv = res["forward_variable"]
        print(f"forward variable of {a.policy}: start state {fv['start_state']}")
        for k, v in fv["states"].items():
            print(f"  state {k}: {v['ticks']} ticks, dq6 command {v['dq6_cmd_mean']:+.4f} rad/s, median gap "
                  f"{v['gap_mm_median']} mm, teacher phases {v['phases']}")
        for c in fv["changes"]:
            print(f"  demo {c['demo']:2d} p{c['position']} {c['t_s']:.2f} s: {c['from']} -> {c['to']} in "
                  f"{c['phase']}, gap {c['gap_mm']} mm, y {c['y_mm']} mm, roll {c['roll_rad']} rad at {c['roll_rate']} rad/s")
    for d in per_demo:
        seq = " -> ".join(f"{c['phase']}@{c['t_s']}s(gap {c['gap_mm']} mm, vx {c['vx_mm_s']})" for c in d["changes"])
        print(f"  demo {d['demo']:2d} p{d['position']} {d['duration_s']:.2f} s: {seq}")


if __name__ == "__main__":
    with script_errors("demo_phases"):
        main()
