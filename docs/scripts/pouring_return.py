"""Why a pouring policy needs to know how full the bottle was (docs/learning.md, Pouring).

    python docs/scripts/pouring_return.py SESSION.mcap [POLICY.json]

1. For each demonstration, at the last tick before the teacher starts the return: the
   distance (standardised: the whole wrench in base axes and q6) to the nearest sample of
   another demonstration at which the teacher was still tilting forward, beside how far the
   same inputs move in one tick.
2. With a policy: its predicted q6 step around the teacher's return, on the recorded inputs.
"""

import sys

import numpy as np

from forcelfd.dataset import DatasetConfig, load_sessions
from forcelfd.policy import Policy

ds = load_sessions(sys.argv[1], DatasetConfig(task="pouring"))
X = np.vstack([np.c_[d.wrench, d.state[:, 5]] for d in ds.demos])
mu, sd = X.mean(0), X.std(0)
step = [d.outputs[:, 5] - d.state[:, 5] for d in ds.demos]  # q6 increment per tick
for i, d in enumerate(ds.demos):
    k = int(np.flatnonzero(step[i] < -0.02)[0]) - 1  # the last tick before the return
    x = (np.r_[d.wrench[k], d.state[k, 5]] - mu) / sd
    near = min((np.linalg.norm((np.c_[e.wrench, e.state[:, 5]][step[j] > 5e-4] - mu) / sd - x, axis=1).min(), j)
               for j, e in enumerate(ds.demos) if j != i)
    own = np.linalg.norm(np.diff((np.c_[d.wrench[k - 5:k], d.state[k - 5:k, 5]] - mu) / sd, axis=0), axis=1).mean()
    print(f"drink {d.labels.get('fill_ml', '?'):>6} ml: returns at q6 {d.state[k, 5]:.2f}; nearest forward-tilting "
          f"sample {near[0]:.2f} sd away (drink {ds.demos[near[1]].labels.get('fill_ml', '?')} ml); "
          f"one tick moves the inputs {own:.2f} sd")
if len(sys.argv) > 2:
    p = Policy.load(sys.argv[2])
    for i, d in enumerate(ds.demos):
        p.reset()
        pred = np.array([p.step(p.inputs_from(wrench_base=w, q=q)).copy() for w, q in zip(d.wrench, d.state)])[:, 5]
        k = int(np.flatnonzero(step[i] < -0.02)[0])
        print(f"drink {d.labels.get('fill_ml', '?'):>6} ml, q6 step around the return (ticks -2..+3): teacher "
              f"{np.round(step[i][k - 2:k + 4], 3)}, policy {np.round(pred[k - 2:k + 4] - d.state[k - 2:k + 4, 5], 3)}")
