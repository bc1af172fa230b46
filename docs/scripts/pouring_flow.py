"""The pouring teacher's return against the flow: per demonstration of a pouring session, the
tick the return starts (the first next-target increment of q6 below -0.02 rad), the change of
the base-frame Fz since the drink's start at that tick (N; the weight that has left), the rate
of Fz over the 0.2 s before it (N/s: the flow as the wrench sees it) and the volume poured
(the demonstration's label), with the correlations across demonstrations.

    forcelfd teleop --task pouring --out /tmp/pour/s.mcap --seed 0
    python docs/scripts/pouring_flow.py /tmp/pour/s.mcap
"""

import argparse

import numpy as np

from forcelfd.dataset import DatasetConfig, load_sessions

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("sessions", nargs="+")
    a = ap.parse_args()
    ds = load_sessions(a.sessions, DatasetConfig(task="pouring"))
    fz_i, q6_i = ds.candidate_names.index("Fz"), ds.state_names.index("q6")
    rows = []
    for d in ds.demos:
        q6, fz = d.state[:, q6_i], d.wrench[:, fz_i]
        inc = d.outputs[:, q6_i] - q6  # the next target over the measured q6
        back = np.nonzero(inc < -0.02)[0]
        if len(back) == 0 or back[0] < 10:
            continue
        on = int(back[0])
        change, rate = fz[on] - fz[0], (fz[on] - fz[on - 10]) / 0.2
        rows.append((change, rate, float(d.labels.get("poured_ml", np.nan))))
        print(f"demo {d.index:2d}  fill {d.labels.get('fill_ml', float('nan')):6.1f} ml  return at {on / ds.rate_hz:5.2f} s  "
              f"Fz change {change:6.3f} N  Fz rate {rate:6.3f} N/s  poured {rows[-1][2]:6.1f} ml")
    c, r, v = np.array(rows).T
    fit = np.polyfit(r, v, 1)
    print(f"correlation across {len(rows)} drinks: Fz rate with poured {np.corrcoef(r, v)[0, 1]:.2f} "
          f"({fit[0]:.1f} ml per N/s), Fz rate with the Fz change at the return {np.corrcoef(r, c)[0, 1]:.2f}")
