"""Replay and simulated-clock teleop speed of this tree against an earlier commit, in one run.

For changes that rewrite the cycle's code in place (issue 27's third step: the same
sessions, so no option to switch old and new in one process), the old path is the old
commit: ``git archive REV`` is unpacked into a temporary folder beside this tree's
untracked parts (the ``forcelfd/devices`` and ``forcelfd/tasks`` symlinks, the compiled
``forcelfd/_ikstep*.so``), and the same measurement runs in a subprocess of each tree in
turn, ``--rounds`` times (interleaved: the machine's load falls on both alike), each under
``OPENBLAS_NUM_THREADS=1``, the order alternating from round to round.

    python experiments/compare_trees.py --base 3a511fc --rounds 3 --json

A measurement: a hand-coded and a scripted-teacher replay trial (position 5, seed 0,
``--cycles`` ms, default 2,000; a shared payload file, no file written) and a teaching session
on the simulated clock (``teleop``: as many cycles, the session writer on), and a teaching
session (``teach``: ``forcelfd teach`` with the GMRa learner alone and the teacher absent,
trials from start 4 until as many cycles, the policy trained once here on four scripted
demonstrations, as ``forcelfd bench teach`` does), each with a
:class:`forcelfd.loop.StageTimes` listener on ``time.perf_counter_ns``: the median cycle (us),
the process's CPU time per cycle and the compute stage's p50 and p99 (us).  A
first, unmeasured run of each tree hashes every cycle record of each path (``sha256``, on
the simulated clock's own stage times), so the output says whether the two trees computed
the same sessions (``same_sessions``).  Reported: per tree and path the fastest round's
median cycle, the least CPU time per cycle and the least compute p50 and p99, and
``ratio_base_over_this`` (> 1: this tree is faster) by each.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PATHS = ("hand-coded", "teacher", "teleop", "teach")

MEASURE = r"""
import hashlib, json, sys, tempfile, time
from pathlib import Path
import numpy as np
from forcelfd.app.replay import ControllerSpec, ReplayConfig, ReplaySession, identify_payload_file
from forcelfd.app.teach import TeachConfig, TeachSession
from forcelfd.bench.replay import _stages
from forcelfd.loop import StageTimes

out = {}
with tempfile.TemporaryDirectory() as folder:
    tmp = Path(folder)
    payload = str(identify_payload_file(tmp / "payload.json", "ball-in-box", 0))
    for what in ("hand-coded", "teacher", "teleop", "teach"):
        n = int(sys.argv[2])
        times, digest = StageTimes(n + 10), hashlib.sha256()
        if what == "teleop":
            ctx = TeachSession(TeachConfig(seed=0, payload=payload), out=tmp / "teleop.mcap")
            loop, run = ctx.loop, lambda: ctx.record(10_000, max_cycles=n)
        elif what == "teach":  # the GMRa learner under the arbitration, the teacher absent
            from forcelfd.app.interactive import InteractiveConfig, InteractiveSession

            k = max(1, n // 500)
            cfg = InteractiveConfig(learners=("gmra",), refit=False, max_trial_s=n / 1000, payload=payload)
            ctx = InteractiveSession(sys.argv[3], [Path(sys.argv[4])], cfg, seed=0, out=tmp / "teach.mcap")
            loop, run = ctx.session.loop, lambda: ctx.trials([4] * k, list(range(k)), max_cycles=n)
        else:
            ctx = ReplaySession(ControllerSpec(what), ReplayConfig(max_trial_s=n / 1000, payload=payload, stall_s=0.0),
                                seed=0)
            loop, run = ctx.session.loop, lambda: ctx.trials([5], [0])
        with ctx:
            if sys.argv[1] == "hash":  # an unmeasured run: the simulated clock's stage times, every record hashed
                loop.add_cycle_listener(lambda lp, rec: digest.update(rec.tobytes()))
            else:
                loop.stage_time_ns = time.perf_counter_ns
                loop.add_stage_listener(times)
            c0 = time.process_time()
            run()
            cpu = time.process_time() - c0
        if sys.argv[1] == "hash":
            out[what] = {"sha256": digest.hexdigest()}
        else:
            st = _stages(times, n)["stage_us"]
            compute = times.durations_ns("compute_force", "compute_arm") / 1e3
            out[what] = {"cycle_us": st["cycle"], "cpu_us_per_cycle": round(cpu / times.cycles * 1e6, 1),
                         "compute_us": {"p50": round(float(np.percentile(compute, 50)), 2),
                                        "p99": round(float(np.percentile(compute, 99)), 2)}}
print(json.dumps(out))
"""


def unpack(rev: str, dest: Path) -> Path:
    """``git archive rev`` in ``dest`` with this tree's untracked runtime parts beside it."""
    r = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True)
    if r.returncode:
        sys.exit(f"compare_trees: cannot take {rev!r} from git: {r.stderr.decode().strip().splitlines()[-1]}")
    archive = r.stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    for name in ("devices", "tasks"):
        link = dest / "forcelfd" / name
        if not link.exists():
            link.symlink_to(Path("..") / name)
    for so in (ROOT / "forcelfd").glob("_ikstep*.so"):
        shutil.copy2(so, dest / "forcelfd" / so.name)
    return dest


def teaching_policy(folder: Path) -> tuple:
    """The teach path's policy (this tree's, for both) and its demonstrations' folder:
    ``forcelfd bench teach``'s own (``forcelfd.bench.teach.bench_policy``)."""
    from forcelfd.bench.teach import bench_policy

    return bench_policy(folder), str(folder / "sessions")


def measure(tree: Path, what: str, cycles: int, teaching: tuple) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, "-c", MEASURE, what, str(cycles), *teaching], cwd=tree, env=env, check=True,
                       capture_output=True, text=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", required=True, help="the earlier commit (any git revision)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cycles", type=int, default=2000, help="cycles (ms) of each trial and session")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.rounds < 1 or a.cycles < 100:
        ap.error("--rounds must be >= 1 and --cycles >= 100")
    with tempfile.TemporaryDirectory() as folder, tempfile.TemporaryDirectory() as other:
        trees = {"base": unpack(a.base, Path(folder)), "this": ROOT}
        teaching = teaching_policy(Path(other))
        digests = {k: measure(tree, "hash", a.cycles, teaching) for k, tree in trees.items()}
        runs = {k: [] for k in trees}
        for i in range(a.rounds):  # the order alternates: neither tree always meets the same moment
            for k in (("base", "this") if i % 2 == 0 else ("this", "base")):
                runs[k].append(measure(trees[k], "time", a.cycles, teaching))
    out = {"base": a.base, "rounds": a.rounds, "cycles": a.cycles, "load_average": [round(v, 2) for v in os.getloadavg()]}
    for path in PATHS:
        row = {}
        for k in trees:
            best = min(runs[k], key=lambda r: r[path]["cycle_us"])[path]
            row[k] = {"cycle_us": best["cycle_us"], "cpu_us_per_cycle": min(r[path]["cpu_us_per_cycle"] for r in runs[k]),
                      "x_median_cycle": round(1e3 / best["cycle_us"], 2), "sha256": digests[k][path]["sha256"],
                      "compute_us": {q: min(r[path]["compute_us"][q] for r in runs[k]) for q in ("p50", "p99")}}
        row["same_sessions"] = digests["base"][path] == digests["this"][path]
        row["ratio_base_over_this"] = round(row["base"]["cycle_us"] / row["this"]["cycle_us"], 3)
        row["ratio_base_over_this_cpu"] = round(row["base"]["cpu_us_per_cycle"] / row["this"]["cpu_us_per_cycle"], 3)
        row["ratio_base_over_this_compute_p50"] = round(row["base"]["compute_us"]["p50"] / row["this"]["compute_us"]["p50"], 3)
        out[path] = row
    if a.json:
        print(json.dumps(out))
    else:
        for path in PATHS:
            r = out[path]
            print(f"{path:10s} base {r['base']['cycle_us']:7.1f} us  this {r['this']['cycle_us']:7.1f} us  "
                  f"ratio {r['ratio_base_over_this']:.3f} (CPU {r['ratio_base_over_this_cpu']:.3f}, compute p50 "
                  f"{r['ratio_base_over_this_compute_p50']:.3f})  "
                  f"same sessions: {r['same_sessions']}")


if __name__ == "__main__":
    main()
