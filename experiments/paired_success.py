"""Two replay runs on the same starts, compared trial by trial.

    python experiments/paired_success.py REFERENCE CANDIDATE [--limit-s 20] [--goal 0.9] [--json]

REFERENCE and CANDIDATE are each a ``forcelfd replay --json`` output or a replay's folder of
trial sessions (``--out``; the outcome read from each session's labels, the trial index from
its file name).  Trials are paired by index: the same ``--seed`` gives trial i the same start
and seed in both runs (checked on ``start_xy``).  A folder of a run still going, or stopped,
counts its trials 0 .. m-1 only, m the first index not finished: the trials that finished
beyond it are the quick ones, and keeping them would flatter the run.  ``--limit-s``: a
success counts only by then (``forcelfd.stats.within``).  Prints both rates with exact
intervals, the ratio candidate / reference with its paired BCa bootstrap interval, exact
McNemar, and whether the interval's low end reaches ``--goal``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from forcelfd.stats import interval, mcnemar_exact, paired_ratio, within

INDEX = re.compile(r"-(\d+)\.mcap$")


def load(source: str) -> dict[int, dict]:
    """index -> result (``success``, ``time_s``, ``start_xy``) of a replay's JSON or folder."""
    path = Path(source)
    if path.is_dir():
        from forcelfd.session import SessionReader

        out = {}
        for f in sorted(path.glob("*.mcap")):
            m = INDEX.search(f.name)
            demos = SessionReader(f).demos
            if m and demos and demos[0].complete:
                out[int(m.group(1))] = demos[0].labels
        return out
    return {int(r["index"]): r for r in json.loads(path.read_text())["trials"]}


def prefix(trials: dict[int, dict]) -> int:
    """m: trials 0 .. m-1 are all there."""
    m = 0
    while m in trials:
        m += 1
    return m


def compare(ref: dict[int, dict], cand: dict[int, dict], limit_s: float | None, goal: float, seed: int = 0) -> dict:
    n = min(prefix(ref), prefix(cand))
    if n == 0:
        raise SystemExit("no trial 0 in one of the runs: nothing to pair")
    for i in range(n):
        a, b = ref[i].get("start_xy"), cand[i].get("start_xy")
        if a is not None and b is not None and [round(v, 5) for v in a] != [round(v, 5) for v in b]:
            raise SystemExit(f"trial {i} starts at {a} in the reference and {b} in the candidate: not paired")
    r = [within(ref[i], limit_s) for i in range(n)]
    c = [within(cand[i], limit_s) for i in range(n)]
    res = {"n": n, "limit_s": limit_s, "unpaired_left_out": {"reference": len(ref) - n, "candidate": len(cand) - n},
           "reference": {"k": sum(r), "ci95": interval(sum(r), n)},
           "candidate": {"k": sum(c), "ci95": interval(sum(c), n)},
           "mcnemar": mcnemar_exact(c, r)}
    if any(r):
        ratio = paired_ratio(c, r, seed=seed)
        res["ratio"] = {"value": ratio["ratio"], "ci95": ratio["ci"], "method": ratio["method"], "goal": goal,
                        "shown": ratio["ci"][0] >= goal, "ruled_out": ratio["ci"][1] < goal}
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("reference")
    p.add_argument("candidate")
    p.add_argument("--limit-s", type=float, default=None, help="a success counts only by this time (s)")
    p.add_argument("--goal", type=float, default=0.9, help="the ratio the candidate should reach (default 0.9)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    res = compare(load(args.reference), load(args.candidate), args.limit_s, args.goal, args.seed)
    if args.json:
        print(json.dumps(res))
        return 0
    n = res["n"]
    for name in ("reference", "candidate"):
        lo, hi = res[name]["ci95"]
        print(f"{name:>9}: {res[name]['k']}/{n} ({100 * lo:.1f}-{100 * hi:.1f} %)")
    mc = res["mcnemar"]
    print(f"only the candidate {mc['only_a']}, only the reference {mc['only_b']}: exact McNemar p = "
          f"{mc['p_two_sided']:.3g} (two-sided)")
    if "ratio" in res:
        q = res["ratio"]
        verdict = "shown" if q["shown"] else "ruled out" if q["ruled_out"] else "not shown"
        print(f"ratio {q['value']:.3f} (95 % paired {q['method']} {q['ci95'][0]:.3f}-{q['ci95'][1]:.3f}); "
              f">= {q['goal']:g}: {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
