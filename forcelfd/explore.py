"""SAIL's simulation-informed perturbations (seed 004, section III-B, eqs. 1-3).

A demonstration becomes ``K`` **keyframes**: joint configurations at evenly spaced times of
its recorded command, each with the pose of the wrist sensor frame in the robot's base frame
(Pinocchio forward kinematics).  A **perturbation** picks 1 to K - 1 keyframes (never the
first, the common start), one basis axis of the base frame for each and either a rotation
about it (through the sensor origin) by a uniform amount in ``[-rot_rad, rot_rad]`` or a
translation along it in ``[-trans_m, trans_m]``; inverse kinematics (Pinocchio's
closed-loop inverse geometry, damped least squares on ``log6``) turns the poses back into
joints.  SAIL's ranges are pi/2 and 0.2 m for table-top pick and place; here they are
scaled to the demonstration (:func:`task_ranges`).  The executed trajectory is the keyframes
reached linearly in joint space at the demonstration's keyframe times.

Each perturbation, simulated, gives an **action distance** (eq. 1: sum over keyframes of
``||x' - x||^2 + theta / 4``, x the sensor position in m, theta the angle between the
orientations in rad) and an **effect distance** (eq. 2: ``||e' - e||^2`` of the scene's
final state against the unperturbed execution's); normalised by their maxima, the **value
score** ``psi = alpha d_a^0 + (1 - alpha)(1 - d_e^0)`` (eq. 3, alpha 0.3) ranks them and the
top 25 % join the execution graph.  This module names no task; ``forcelfd.app.explore``
simulates through the task's runner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError, DataError

KINDS = ("rotation", "translation")


def keyframe_indices(n: int, k: int) -> np.ndarray:
    """``k`` indices evenly spaced over ``n`` samples, first and last included."""
    if not (2 <= k <= n):
        raise ConfigError(f"keyframes must be between 2 and the demonstration's {n} samples, got {k}")
    return np.round(np.linspace(0, n - 1, k)).astype(int)


def sensor_poses(arm, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3, 3) R_world_sensor and (K, 3) p_world_sensor of joint configurations (K, nq)."""
    import pinocchio as pin

    data = arm.new_data()
    R, p = [], []
    for q in np.atleast_2d(Q):
        pin.framesForwardKinematics(arm.model, data, np.asarray(q, dtype=float))
        M = data.oMf[arm.sensor_frame_id]
        R.append(M.rotation.copy())
        p.append(M.translation.copy())
    return np.array(R), np.array(p)


def solve_ik(arm, q0, R_target, p_target, iters: int = 300, tol: float = 1e-8, damping: float = 1e-6):
    """Joints (nq,) putting the sensor frame at (``R_target``, ``p_target``), from ``q0``:
    Pinocchio's closed-loop inverse geometry (error ``log6(M^-1 M_target)``, Jacobian through
    ``Jlog6``, damped least squares), clipped to the joint limits.  Returns (q, residual):
    the residual's norm (rad and m mixed, as ``log6``) tells how well it was reached."""
    import pinocchio as pin

    model, data, fid = arm.model, arm.new_data(), arm.sensor_frame_id
    target = pin.SE3(np.asarray(R_target, dtype=float), np.asarray(p_target, dtype=float))
    q = np.array(q0, dtype=float)
    err = np.full(6, np.inf)
    for _ in range(iters):
        pin.framesForwardKinematics(model, data, q)
        iMd = data.oMf[fid].actInv(target)
        err = pin.log(iMd).vector
        if float(err @ err) < tol * tol:
            break
        J = -pin.Jlog6(iMd.inverse()) @ pin.computeFrameJacobian(model, data, q, fid)
        v = -J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        q = np.clip(pin.integrate(model, q, 0.5 * v), arm.q_lower, arm.q_upper)
    return q, float(np.linalg.norm(err))


def rotation_about(axis: int, angle: float) -> np.ndarray:
    """(3, 3) the rotation by ``angle`` rad about base axis ``axis`` (0, 1, 2)."""
    import pinocchio as pin

    e = np.zeros(3)
    e[axis] = angle
    return pin.exp3(e)


@dataclass(frozen=True)
class Perturbation:
    """Which keyframes move (``keyframes``, indices >= 1), each about or along which base
    axis (``axes``), how (``kinds``: rotation or translation) and by how much (``amounts``,
    rad or m)."""

    keyframes: tuple
    axes: tuple
    kinds: tuple
    amounts: tuple

    def describe(self) -> list[dict]:
        return [{"keyframe": int(k), "axis": "xyz"[a], "kind": kd, "amount": round(float(v), 5)}
                for k, a, kd, v in zip(self.keyframes, self.axes, self.kinds, self.amounts)]


def draw_perturbation(rng: np.random.Generator, n_keyframes: int, rot_rad: float, trans_m: float) -> Perturbation:
    """SAIL's draw: 1 to K - 1 of the keyframes after the first, each along a random base
    axis, rotated in [-rot_rad, rot_rad] or translated in [-trans_m, trans_m]."""
    if n_keyframes < 2:
        raise ConfigError("a perturbation needs at least 2 keyframes")
    m = int(rng.integers(1, n_keyframes))  # 1 .. K - 1
    keys = tuple(sorted(int(k) for k in rng.choice(np.arange(1, n_keyframes), size=m, replace=False)))
    axes = tuple(int(a) for a in rng.integers(0, 3, size=m))
    kinds = tuple(KINDS[int(i)] for i in rng.integers(0, 2, size=m))
    amounts = tuple(float(rng.uniform(-1, 1)) * (rot_rad if kd == "rotation" else trans_m) for kd in kinds)
    return Perturbation(keys, axes, kinds, amounts)


def perturbed_keyframes(arm, Q: np.ndarray, pert: Perturbation) -> tuple[np.ndarray, float]:
    """(K, nq) the keyframes with ``pert`` applied (inverse kinematics from each original
    keyframe) and the largest IK residual."""
    R, p = sensor_poses(arm, Q)
    out, worst = np.array(Q, dtype=float), 0.0
    for k, a, kd, v in zip(pert.keyframes, pert.axes, pert.kinds, pert.amounts):
        Rk, pk = R[k], p[k].copy()
        if kd == "rotation":
            Rk = rotation_about(a, v) @ Rk
        else:
            pk[a] += v
        out[k], res = solve_ik(arm, Q[k], Rk, pk)
        worst = max(worst, res)
    return out, worst


def action_distance(arm, Q0: np.ndarray, Q1: np.ndarray) -> float:
    """Eq. 1 between two keyframe sets (K, nq): ``sum_k ||x1 - x0||^2 + theta_k / 4``."""
    R0, p0 = sensor_poses(arm, Q0)
    R1, p1 = sensor_poses(arm, Q1)
    total = 0.0
    for a, b, x, y in zip(R0, R1, p0, p1):
        c = (np.trace(a.T @ b) - 1.0) / 2.0
        total += float(np.sum((y - x) ** 2)) + math.acos(max(-1.0, min(1.0, c))) / 4.0
    return total


def effect_distance(e0, e1) -> float:
    """Eq. 2: ``||e1 - e0||^2`` of the scene's final state (objects' positions, ...)."""
    return float(np.sum((np.asarray(e1, dtype=float) - np.asarray(e0, dtype=float)) ** 2))


def value_scores(d_a, d_e, alpha: float = 0.3) -> np.ndarray:
    """Eq. 3 on distances normalised by their maxima: ``alpha d_a^0 + (1 - alpha)(1 - d_e^0)``."""
    if not 0.0 <= alpha <= 1.0:
        raise ConfigError(f"alpha must be in [0, 1], got {alpha!r}")
    d_a, d_e = np.asarray(d_a, dtype=float), np.asarray(d_e, dtype=float)
    if len(d_a) != len(d_e) or len(d_a) == 0:
        raise DataError("value scores need one action and one effect distance per perturbation")
    na = d_a / d_a.max() if d_a.max() > 0 else np.zeros_like(d_a)
    ne = d_e / d_e.max() if d_e.max() > 0 else np.zeros_like(d_e)
    return alpha * na + (1.0 - alpha) * (1.0 - ne)


def top_fraction(psi, fraction: float = 0.25) -> np.ndarray:
    """(N,) bool: the ``ceil(fraction N)`` highest value scores (ties: the earlier)."""
    psi = np.asarray(psi, dtype=float)
    n = max(1, math.ceil(fraction * len(psi) - 1e-9))
    keep = np.zeros(len(psi), dtype=bool)
    keep[np.argsort(-psi, kind="stable")[:n]] = True
    return keep


def task_ranges(arm, Q: np.ndarray, min_rot_rad: float = 0.05, min_trans_m: float = 0.01) -> tuple[float, float]:
    """Perturbation ranges scaled to the demonstration: the largest rotation and the largest
    displacement of any keyframe from the first (at least the floors)."""
    R, p = sensor_poses(arm, Q)
    rot = max(math.acos(max(-1.0, min(1.0, (np.trace(R[0].T @ r) - 1) / 2))) for r in R)
    trans = float(np.max(np.linalg.norm(p - p[0], axis=1)))
    return max(rot, min_rot_rad), max(trans, min_trans_m)


def joint_trajectory(Q: np.ndarray, t_s: np.ndarray, dt_s: float, hold_s: float = 0.0) -> np.ndarray:
    """(T, nq) joint targets every ``dt_s``: the keyframes ``Q`` (K, nq) reached linearly at
    times ``t_s`` (K,), then held ``hold_s``."""
    t = np.arange(0.0, t_s[-1] + hold_s + 1e-12, dt_s)
    return np.column_stack([np.interp(t, t_s, Q[:, j]) for j in range(Q.shape[1])])


__all__ = ["KINDS", "Perturbation", "action_distance", "draw_perturbation", "effect_distance", "joint_trajectory",
           "keyframe_indices", "perturbed_keyframes", "rotation_about", "sensor_poses", "solve_ik", "task_ranges",
           "top_fraction", "value_scores"]
