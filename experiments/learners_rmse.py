"""SOGP, GMRa and GMR offline: RMSE of each learner's targets on held-out demonstrations.

    python experiments/learners_rmse.py SESSION.mcap [SESSION ...] --task ball-in-box \
        [--holdout 4] [--states 3] [--seed 0] [--json OUT]

Every ``--holdout``-th demonstration is held out; the policy is trained on the others
(``forcelfd.learn.train``, MIFS-U as ``forcelfd train``'s default, the HMM at ``--states`` states:
no sweep), the SOGP learner (``forcelfd.learners.SOGPLearner``, its defaults: length scale half
the training spread, capacity 200) learns the same training demonstrations in order.  On each
held-out demonstration, from its start: GMRa (the forward variable from a reset), GMR (the same
states) and the SOGP predict what the policy learns (``Dataset.targets``: a velocity, or
pouring's increment over the joints).  Prints the RMSE per learner (over all outputs, in the
outputs' units) and per output.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from forcelfd.dataset import DatasetConfig, load_sessions, make_dataset
from forcelfd.hmm import HMMConfig
from forcelfd.learn import TrainSettings, train
from forcelfd.learners import SOGPLearner
from forcelfd.refine import training_arrays
from forcelfd.cli import script_errors


def _targets(policy, X: np.ndarray) -> np.ndarray:
    """The policy's predicted targets over one demonstration, from a reset (its output less
    the offset inputs, as it learned them)."""
    policy.reset()
    Y = np.array([policy.step(x) for x in X])
    if policy.output_offset is not None:
        Y = Y - X[:, policy.output_offset]
    return Y


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sessions", nargs="+")
    ap.add_argument("--task", default="ball-in-box")
    ap.add_argument("--holdout", type=int, default=4, help="every K-th demonstration is held out (default 4)")
    ap.add_argument("--states", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, metavar="OUT")
    args = ap.parse_args(argv)
    cfg = DatasetConfig(task=args.task)
    ds = load_sessions(args.sessions, cfg)
    held = ds.demos[args.holdout - 1::args.holdout]
    kept = [d for d in ds.demos if not any(d is h for h in held)]
    if not held or not kept:
        print("need at least one demonstration to train on and one to hold out", file=sys.stderr)
        return 2
    result = train(make_dataset(kept, cfg), TrainSettings(states=(args.states,), hmm=HMMConfig(n_jobs=1),
                                                        seed=args.seed))
    policy = result.policy
    Xs, Ys = training_arrays(policy, make_dataset(kept, cfg))
    Xh, Yh = training_arrays(policy, make_dataset(held, cfg))
    sogp = SOGPLearner(policy)
    sogp.seed(Xs, Ys)
    gmr = dataclasses.replace(policy, regression="gmr")
    preds = {"gmra": [_targets(policy, X) for X in Xh], "gmr": [_targets(gmr, X) for X in Xh],
             "sogp": [sogp.predict_targets(X) for X in Xh]}
    truth = np.vstack(Yh)
    names = policy.output_names
    out = {"task": args.task, "train_demos": len(kept), "held_out_demos": len(held), "states": args.states,
           "inputs": policy.input_names, "held_out_samples": int(len(truth)), "sogp_basis": sogp.sogp.n_basis_,
           "rmse": {}, "rmse_per_output": {}}
    for name, P in preds.items():
        e = np.vstack(P) - truth
        out["rmse"][name] = round(float(np.sqrt(np.mean(e ** 2))), 6)
        out["rmse_per_output"][name] = dict(zip(names, np.sqrt(np.mean(e ** 2, axis=0)).round(6).tolist()))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"{args.task}: trained on {len(kept)} demonstrations, {len(held)} held out ({len(truth)} samples); "
          f"inputs {', '.join(policy.input_names)}; {args.states} states; SOGP {sogp.sogp.n_basis_} basis vectors")
    for name, v in out["rmse"].items():
        print(f"  {name:5s} RMSE {v:.5f}")
    return 0


if __name__ == "__main__":
    with script_errors("learners_rmse"):
        sys.exit(main())
