"""Print a trace from ``trace_trial.py`` at about 24 evenly spaced policy ticks: the ball in the
box frame (mm), the floor's slope along box x and y (degrees: the direction gravity pulls the
ball, from the box orientation), the joint velocities sent to q5 and q6 (rad/s) and the HMM
state with the largest weight.

    python experiments/trace_summary.py OUT.npz [--rows 24]
    python experiments/trace_summary.py OUT.npz --passes [--json]

``--passes``: instead, each pass of the ball through the hole's mouth: the ticks where the ball
lies against the hole wall (its centre within 2 mm of the closest it gets to the wall's inner
face) and lined up with the hole (its centre within the hole's width less the ball's
diameter, so that it fits through), with the speed along the wall as it entered (mm/s), how
far into the wall it got (mm past the inner face), the floor's slope towards the hole
(degrees) and whether the ball left. Geometry: the default ``BallInBoxConfig``.
"""

import argparse
import json

import numpy as np
from forcelfd.cli import script_errors


def hole_passes(d) -> list[dict]:
    """The passes through the hole's mouth in a trace (see the module docstring)."""
    from forcelfd.tasks.ball_in_box import BallInBoxConfig

    c = BallInBoxConfig()
    r = c.ball_diameter_m / 2
    x_wall = c.interior_m[0] / 2 - r  # the ball centre against the hole wall's inner face
    half = (c.hole_width_m - c.ball_diameter_m) / 2
    t, b, Rb = d["t"], d["ball"], d["Rb"]
    g = np.einsum("nji,j->ni", Rb, np.array([0.0, 0.0, -1.0]))
    slope_x = np.degrees(np.arctan2(g[:, 0], -g[:, 2]))
    inside = (b[:, 0] >= x_wall - 0.002) & (np.abs(b[:, 1] - c.hole_y_m) <= half)
    vy = np.gradient(b[:, 1], t) if len(t) > 1 else np.zeros(len(t))
    out, k = [], 0
    while k < len(t):
        if not inside[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(t) and inside[j + 1]:
            j += 1
        out.append({"t_s": round(float(t[k] - t[0]), 3), "ticks": j - k + 1,
                    "speed_along_wall_mm_s": round(float(abs(vy[k])) * 1e3, 1),
                    "depth_mm": round(float(b[k:j + 1, 0].max() - x_wall) * 1e3, 1),
                    "slope_to_hole_deg": round(float(slope_x[k:j + 1].max()), 2),
                    "left": bool(j == len(t) - 1 and b[j, 0] > x_wall + 0.005)})
        k = j + 1
    return out

if __name__ == "__main__":
    with script_errors("trace_summary"):
        ap = argparse.ArgumentParser()
        ap.add_argument("trace")
        ap.add_argument("--rows", type=int, default=24)
        ap.add_argument("--passes", action="store_true")
        ap.add_argument("--json", action="store_true")
        a = ap.parse_args()
        d = np.load(a.trace, allow_pickle=True)
        if a.passes:
            p = hole_passes(d)
            if a.json:
                print(json.dumps({"passes": p, "outcome": json.loads(str(d["result"]))["outcome"]}))
            else:
                for e in p:
                    print(" ".join(f"{k} {v}" for k, v in e.items()))
            raise SystemExit(0)
        t, b, Rb, dq, al = d["t"], d["ball"], d["Rb"], d["dq"], d["alpha"]
        g = np.einsum("nji,j->ni", Rb, np.array([0.0, 0.0, -1.0]))  # gravity in the box frame
        slope = np.degrees(np.arctan2(g[:, :2], -g[:, 2:3]))
        for k in range(0, len(t), max(1, len(t) // a.rows)):
            print(f"t {t[k] - t[0]:5.2f} s  ball x, y {b[k, 0] * 1e3:6.1f} {b[k, 1] * 1e3:6.1f} mm  "
                  f"slope x, y {slope[k, 0]:5.1f} {slope[k, 1]:5.1f} deg  dq5, dq6 {dq[k, 4]:6.3f} {dq[k, 5]:6.3f}  "
                  f"state {al[k].argmax()} ({al[k].max():.2f})")
