"""Bench section ``payload``: per-cycle payload compensation and the teleop IK step.

Each figure is measured against the obvious alternative in the same run:

- dynamic compensation (``Compensator.external``: rnea + frameBodyRegressor on reused Data)
  vs the payload appended as a body to the last link and ``pin.rnea`` run on the model with
  and without it (joint force difference moved to the sensor frame), and vs the regressor
  path written naively (fresh Data and arrays each cycle);
- quasi-static compensation (gravity from R_world_sensor) vs the regressor path with dq = ddq = 0;
- one ``TeleopMapping.step`` vs the same damped least-squares step written the obvious way
  (fresh Data, ``numpy.linalg.solve``, ``numpy.clip``).

Both compensation alternatives must agree with ``Compensator`` (``max_abs_diff`` figures).
"""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin

from . import time_per_call_us
from ..interfaces import HapticState
from ..payload import AccelerationEstimator, Compensator, PayloadParams
from ..robot import load_arm
from ..teleop import TeleopConfig, TeleopMapping, compiled_available

TARGET_COMPENSATION_US = 30.0
TARGET_TELEOP_US = 100.0


def _states(rng, n: int):
    q = rng.uniform(-np.pi, np.pi, (n, 6))
    dq = rng.uniform(-1.5, 1.5, (n, 6))
    ddq = rng.uniform(-6.0, 6.0, (n, 6))
    w = rng.normal(0.0, 3.0, (n, 6))
    return [(q[i], dq[i], ddq[i], w[i]) for i in range(n)]


class AppendedBody:
    """The alternative: the payload as a body of a second model, its wrench from two rnea."""

    def __init__(self, arm, params: PayloadParams):
        self.model = arm.model
        self.data = arm.model.createData()
        frame = arm.model.frames[arm.sensor_frame_id]
        self.joint = frame.parentJoint
        self.jMs = frame.placement
        self.loaded = pin.Model(arm.model)
        inertia = pin.Inertia.FromDynamicParameters(np.array(params.pi))
        self.loaded.appendBodyToJoint(self.joint, inertia, self.jMs)
        self.loaded_data = self.loaded.createData()
        self.bias = np.array(params.bias)

    def external(self, q, dq, ddq, wrench_sensor):
        pin.rnea(self.loaded, self.loaded_data, q, dq, ddq)
        pin.rnea(self.model, self.data, q, dq, ddq)
        f_joint = self.loaded_data.f[self.joint] - self.data.f[self.joint]  # sensor on payload
        f_sensor = self.jMs.actInv(f_joint).vector
        return wrench_sensor - self.bias + f_sensor


def _naive_external(arm, params):
    def external(q, dq, ddq, wrench_sensor):
        data = arm.model.createData()
        pin.rnea(arm.model, data, np.array(q), np.array(dq), np.array(ddq))
        Y = pin.frameBodyRegressor(arm.model, data, arm.sensor_frame_id)
        return np.asarray(wrench_sensor) - np.asarray(params.bias) - (-(Y @ np.asarray(params.pi)))

    return external


def _regressor_quasi_static(arm, params):
    data, zero = arm.model.createData(), np.zeros(6)

    def external(q, dq, ddq, wrench_sensor):
        pin.rnea(arm.model, data, q, zero, zero)
        return wrench_sensor - params.bias + pin.frameBodyRegressor(arm.model, data, arm.sensor_frame_id) @ params.pi

    return external


def _max_diff(f, g, states) -> float:
    return float(max(np.max(np.abs(f(*s) - g(*s))) for s in states))


def _cycling(fn, states):
    it = itertools.cycle(states)
    return lambda: fn(*next(it))


def _interleaved(fns: dict, n: int, repeat: int) -> dict:
    """Time each zero-argument callable, one round of ``n`` calls each in turn, ``repeat``
    times, so that load from other jobs falls on all of them alike; best and median round."""
    rounds = {name: [] for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            rounds[name].append(time_per_call_us(fn, n, 1)["best_us"])
    return {
        name: {"best_us": min(r), "median_us": round(float(np.median(r)), 3)} for name, r in rounds.items()
    }


def _ratio(a: dict, b: dict) -> float:
    return round(b["best_us"] / a["best_us"], 2)


def _compensation(arm, params, states, n, repeat) -> dict:
    dyn = Compensator(arm, params, "dynamic")
    qs = Compensator(arm, params, "quasi-static")
    appended = AppendedBody(arm, params)
    naive = _naive_external(arm, params)
    reg_qs = _regressor_quasi_static(arm, params)
    fns = {
        "dynamic_us": dyn.external,
        "dynamic_appended_body_rnea_us": appended.external,
        "dynamic_naive_regressor_us": naive,
        "quasi_static_us": qs.external,
        "quasi_static_regressor_us": reg_qs,
    }
    out = _interleaved({k: _cycling(f, states) for k, f in fns.items()}, n, repeat)
    out["ratio_appended_body_over_ours"] = _ratio(out["dynamic_us"], out["dynamic_appended_body_rnea_us"])
    out["ratio_naive_over_ours"] = _ratio(out["dynamic_us"], out["dynamic_naive_regressor_us"])
    out["ratio_quasi_static_regressor_over_ours"] = _ratio(out["quasi_static_us"], out["quasi_static_regressor_us"])
    out["max_abs_diff_appended_body"] = _max_diff(dyn.external, appended.external, states)
    out["max_abs_diff_quasi_static_paths"] = _max_diff(qs.external, reg_qs, states)
    out["target_us"] = TARGET_COMPENSATION_US
    out["target_met"] = max(out["dynamic_us"]["best_us"], out["quasi_static_us"]["best_us"]) <= TARGET_COMPENSATION_US
    return out


def _naive_teleop_step(arm, cfg: TeleopConfig):
    """The same DLS step as TeleopMapping, written the obvious way."""
    lo, hi = arm.q_lower + cfg.joint_limit_margin_rad, arm.q_upper - cfg.joint_limit_margin_rad
    dq_max = cfg.velocity_limit_fraction * arm.dq_max

    def step(q, p_t, R_t):
        data = arm.model.createData()
        pin.framesForwardKinematics(arm.model, data, q)
        J = pin.computeFrameJacobian(arm.model, data, q, arm.sensor_frame_id, pin.LOCAL_WORLD_ALIGNED)
        oMf = data.oMf[arm.sensor_frame_id]
        err = np.concatenate([p_t - oMf.translation, pin.log3(R_t @ oMf.rotation.T)])
        dq = J.T @ np.linalg.solve(J @ J.T + cfg.ik_damping**2 * np.eye(6), err * cfg.ik_gain / cfg.dt_s)
        dq = dq / max(1.0, float(np.max(np.abs(dq) / dq_max)))
        return np.clip(q + dq * cfg.dt_s, lo, hi)

    return step


def _teleop(arm, rng, n, repeat) -> dict:
    cfg = TeleopConfig()
    tm = TeleopMapping(arm, cfg)
    q0 = np.array([0.2, -1.3, 1.6, -1.9, -1.57, 0.3])
    tm.reset(q0)
    tm.step(HapticState(0, np.zeros(3), np.eye(3), buttons=1), q0)
    handles = [
        HapticState(0, rng.normal(0, 0.002, 3), pin.exp3(rng.normal(0, 0.01, 3)), buttons=1) for _ in range(64)
    ]
    naive = _naive_teleop_step(arm, cfg)
    p_t = tm.step(handles[0], q0).p_world_target
    R_t = np.eye(3)
    calls = {"ours": _cycling(lambda h: tm.step(h, q0), [(h,) for h in handles]), "naive": lambda: naive(q0, p_t, R_t)}
    if compiled_available():  # the same mapping with the step in forcelfd._ikstep
        tc = TeleopMapping(arm, cfg, compiled=True)
        tc.reset(q0)
        tc.step(HapticState(0, np.zeros(3), np.eye(3), buttons=1), q0)
        calls["compiled"] = _cycling(lambda h: tc.step(h, q0), [(h,) for h in handles])
    # ours also maps the handle to the target pose and checks its inputs; the naive one does not
    t = _interleaved(calls, n, repeat)
    ours, alt = t["ours"], t["naive"]
    comp = t.get("compiled")
    return {
        "step_us": ours,
        "naive_step_us": alt,
        "ratio_naive_over_ours": _ratio(ours, alt),
        # the whole TeleopMapping.step with the engaged step compiled (None: not built)
        "compiled_step_us": comp,
        "ratio_python_over_compiled": None if comp is None else _ratio(comp, ours),
        "target_us": TARGET_TELEOP_US,
        "target_met": ours["best_us"] <= TARGET_TELEOP_US,
    }


def run(seed: int = 0, quick: bool = False) -> dict:
    rng = np.random.default_rng(seed)
    arm = load_arm()
    box = pin.Inertia.FromBox(0.6, 0.10, 0.08, 0.06)
    bias = [0.8, -0.4, 1.5, 0.03, -0.02, 0.01]
    params = PayloadParams.from_inertia(0.6, [0.012, -0.007, 0.04], box.inertia, bias=bias)
    states = _states(rng, 64)
    n, repeat = (2000, 3) if quick else (4000, 15)
    est = AccelerationEstimator(6)
    t = itertools.count(0, 1_000_000)
    return {
        "compensation": _compensation(arm, params, states, n, repeat),
        "acceleration_estimator_us": time_per_call_us(lambda: est.update(states[0][1], next(t)), n, repeat),
        "teleop": _teleop(arm, rng, n // 2, repeat),
        "calls_per_round": n,
    }
