"""The pouring teacher's drinks of ``forcelfd teleop --task pouring``, logged every 20 ms: when
it returns and how much had left the bottle by then (docs/learning.md, Pouring).

    python docs/scripts/pouring_teacher_trace.py [SEED] [--demos N]

Per drink, the same summary as ``pouring_trace.py`` prints for a policy: the tick the
commanded q6 starts back (the first 20 ms step below -0.02 rad), what had left the bottle by
then (ml), the flow over the 0.2 s before (ml/s), what left after, the final poured volume;
and the teacher's own criterion when it decided (``left_seen + flow * anticipation``).
It runs the recording's session without a file (the same drinks as the command above) and reads
TeachSession's private ``_demo`` (a diagnostic, not an interface).
"""

import argparse
import json

import numpy as np

from forcelfd.sim import TeachConfig, TeachSession

if __name__ == "__main__":
    a = argparse.ArgumentParser()
    a.add_argument("seed", nargs="?", type=int, default=0)
    a.add_argument("--demos", type=int, default=12)
    args = a.parse_args()
    s = TeachSession(TeachConfig(task="pouring", seed=args.seed))
    runner, teacher = s.runner, s.runner.teacher
    logs, cur = [], {}
    on_cycle = s.loop.on_cycle

    def logged(loop, rec):
        d = s._demo
        if d is not None:
            if cur.get("index") != d["index"]:
                cur.clear()
                cur.update(index=d["index"], t=[], qc=[], left=[], fill=d["labels"].get("fill_ml"))
                logs.append(cur.copy())
            if int(rec["cycle"]) % 20 == 0:
                L = logs[-1]
                L["t"].append(s.world.time_ns * 1e-9)
                L["qc"].append(float(rec["q_cmd"][5]))
                L["left"].append(runner.task.view().left_ml)
                if teacher.decision and "decision" not in L:
                    dec = dict(teacher.decision)
                    dec["criterion_ml"] = dec["left_seen_ml"] + dec["flow_ml_s"] * teacher.anticipation_s
                    L["decision"] = dec
        on_cycle(loop, rec)

    s.loop.on_cycle = logged
    with s:
        s.record(args.demos)
    for L, r in zip(logs, s.results):
        t, qc, left = np.array(L["t"]), np.array(L["qc"]), np.array(L["left"])
        st = np.diff(qc, prepend=qc[0])
        k = int(np.flatnonzero(st < -0.02)[0]) if (st < -0.02).any() else len(t) - 1
        j = int(np.searchsorted(t, t[k] - 0.2))
        dec = L.get("decision", {})
        print(json.dumps({"fill_ml": r.get("fill_ml"), "q6_at_return": round(float(qc[k]), 3),
                          "left_at_return_ml": round(float(left[k]), 1),
                          "flow_ml_s": round(float((left[k] - left[j]) / max(t[k] - t[j], 1e-9)), 1),
                          "after_ml": round(float(left[-1] - left[k]), 1), "poured_ml": r.get("poured_ml"),
                          "criterion_ml": round(dec.get("criterion_ml", float("nan")), 1),
                          "left_seen_ml": dec.get("left_seen_ml")}))
