"""A pouring policy's HMM states, as docs/learning.md ("The policy's overpours, traced") reads
them.

    python experiments/pouring_states.py POLICY.json

Per state: the mean and sd of every ``@start`` input (standardised units, so the covariance
floor's sd is sqrt(floor), 0.032 at the default 1e-3), of ``Fx`` (N) and ``q6`` (rad), the
predicted q6 step (rad per tick), the log-determinant of the input covariance (a broad
state: a larger value, a lower peak density), the self-transition and the exits (the other
states it moves to with probability above 1e-4 per tick).
"""

import json
import sys

import numpy as np
from forcelfd.cli import script_errors

if __name__ == "__main__":
    with script_errors("pouring_states"):
        d = json.load(open(sys.argv[1]))
        names = d["inputs"]["names"]
        mean, scale = np.array(d["inputs"]["mean"]), np.array(d["inputs"]["scale"])
        mu, C, A = (np.array(d["hmm"][k]) for k in ("means", "covars", "transmat"))
        dx = len(names)
        out = d["outputs"]
        out_mean, out_scale = np.array(out.get("mean", np.zeros(6))), np.array(out.get("scale", np.ones(6)))
        for s in range(len(mu)):
            parts = [f"state {s}:"]
            for i, n in enumerate(names):
                if n.endswith("@start"):
                    parts.append(f"{n} {mu[s, i]:+.3f} sd {np.sqrt(C[s, i, i]):.3f}")
            for n in ("Fx", "q6"):
                if n in names:
                    i = names.index(n)
                    parts.append(f"{n} {mu[s, i] * scale[i] + mean[i]:+.3f} sd {np.sqrt(C[s, i, i]) * scale[i]:.3f}")
            parts.append(f"q6 step {mu[s, dx + 5] * out_scale[5] + out_mean[5]:+.4f}")
            parts.append(f"logdet {np.linalg.slogdet(C[s][:dx, :dx])[1]:.1f}")
            parts.append(f"self {A[s, s]:.4f}")
            parts.append("exits " + ", ".join(f"{k} {A[s, k]:.4f}" for k in range(len(mu)) if k != s and A[s, k] > 1e-4))
            print("  ".join(parts))
