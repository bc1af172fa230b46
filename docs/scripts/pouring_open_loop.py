"""A pouring policy replayed on its own training drinks (inputs from the recording, one reset
per drink): when its q6 step turns back against when the teacher's did
(docs/learning.md, "Five more levers").

    python docs/scripts/pouring_open_loop.py SESSION.mcap POLICY.json [--regression gmr]

Per drink: the tick the teacher's commanded q6 step first falls below -0.02 rad, the tick the
policy's does, the difference (positive: the policy later) and the change of Fz since the
drink's start at both. Then the mean and sd of the difference. The inputs after the teacher's
return carry the return's own forces, so a policy that is on time here may still be late when
it must start the return itself (closed loop).
"""

import argparse
import dataclasses
import json

import numpy as np

from forcelfd.dataset import DatasetConfig, load_sessions
from forcelfd.policy import Policy

if __name__ == "__main__":
    a = argparse.ArgumentParser()
    a.add_argument("session")
    a.add_argument("policy")
    a.add_argument("--regression", default=None, choices=["gmra", "gmr"])
    args = a.parse_args()
    policy = Policy.load(args.policy)
    if args.regression:
        policy = dataclasses.replace(policy, regression=args.regression)
    ds = load_sessions(args.session, DatasetConfig(**{k: policy.training["dataset"][k] for k in
                                                      ("task", "rate_hz", "next_target", "start_inputs")}))
    selected = policy.features["selected"]
    names = policy.input_names
    fz, fz0 = names.index("Fz"), names.index("Fz@start")
    late = []
    for d in ds.demos:
        X = ds.demo_inputs(d, selected)
        policy.reset()
        step_policy = np.array([policy.step(x) for x in X])[:, 5] - d.state[:, 5]
        step_teacher = d.outputs[:, 5] - d.state[:, 5]
        kt = int(np.argmax(step_teacher < -0.02))
        kp = int(np.argmax(step_policy < -0.02)) if np.any(step_policy < -0.02) else len(X) - 1
        late.append(kp - kt)
        dfz = X[:, fz] - X[:, fz0]
        print(json.dumps({"fill_ml": d.labels.get("fill_ml"), "teacher_tick": kt, "policy_tick": kp, "late_ticks": kp - kt,
                          "dFz_teacher_N": round(float(dfz[kt]), 2), "dFz_policy_N": round(float(dfz[kp]), 2)}))
    print(json.dumps({"late_ticks_mean": round(float(np.mean(late)), 2), "late_ticks_sd": round(float(np.std(late)), 2)}))
