"""Payload identification and compensation against known payloads simulated with Pinocchio.

Truth: a 0.6 kg box (10 x 8 x 6 cm) whose centre of mass is 4 cm out of the flange and off
axis, a sensor bias, and sensor noise of 0.05 N / 0.003 N m.  One test is independent of
Pinocchio's regressor: the payload wrench from the Newton-Euler equations written out by
hand from Pinocchio's frame velocity and classical acceleration.
"""

import json
import math

import numpy as np
import pinocchio as pin
import pytest

from forcelfd.errors import ConfigError, DataError, IdentificationError
from forcelfd.payload import (
    COND_MAX,
    AccelerationEstimator,
    Compensator,
    PayloadParams,
    identify,
    regressor,
)
from forcelfd.robot import load_arm

NOISE = np.array([0.05, 0.05, 0.05, 0.003, 0.003, 0.003])
BIAS = np.array([0.8, -0.4, 1.5, 0.03, -0.02, 0.01])
COM = np.array([0.012, -0.007, 0.04])


@pytest.fixture(scope="module")
def arm():
    return load_arm()


@pytest.fixture(scope="module")
def truth():
    box = pin.Inertia.FromBox(0.6, 0.10, 0.08, 0.06)
    return PayloadParams.from_inertia(0.6, COM, box.inertia, bias=BIAS)


def exciting_trajectory(rng, n, dt, dq_max=1.5, ddq_max=6.0, q0=None):
    """Finite Fourier series per joint (Swevers-style exciting motion), scaled so that
    |dq| <= dq_max rad/s and |ddq| <= ddq_max rad/s^2.  Returns q, dq, ddq (n, 6) exact."""
    t = np.arange(n)[:, None, None] * dt
    k = np.arange(1, 6)[None, None, :]
    wk = 2 * np.pi * 0.2 * k
    a, b = rng.normal(size=(2, 1, 6, 5)) / k
    dq = np.sum(a * np.cos(wk * t) + b * np.sin(wk * t), axis=2)
    ddq = np.sum(-a * wk * np.sin(wk * t) + b * wk * np.cos(wk * t), axis=2)
    s = np.minimum(dq_max / np.abs(dq).max(0), ddq_max / np.abs(ddq).max(0))
    q = np.sum(a * np.sin(wk * t) / wk - b * np.cos(wk * t) / wk, axis=2)
    q0 = rng.uniform(-1.0, 1.0, 6) if q0 is None else q0
    return q0 + s * q, s * dq, s * ddq


def measure(arm, params, q, dq, ddq, rng, wrench_ext=None):
    """What the sensor reads: bias + payload reading (+ external wrench) + noise."""
    w = np.array([params.bias - regressor(arm, q[i], dq[i], ddq[i]) @ params.pi for i in range(len(q))])
    if wrench_ext is not None:
        w += wrench_ext
    return w + rng.normal(size=w.shape) * NOISE


def static_poses(rng, n_poses, per_pose):
    q = rng.uniform(-np.pi, np.pi, (n_poses, 6))
    return np.repeat(q, per_pose, axis=0)


@pytest.fixture(scope="module")
def dynamic_fit(arm, truth):
    rng = np.random.default_rng(7)
    q, dq, ddq = exciting_trajectory(rng, 2000, 0.005)
    w = measure(arm, truth, q, dq, ddq, rng)
    return identify(arm, q, dq, ddq, w, mode="dynamic")


# -- sign convention and the Newton-Euler terms --------------------------------------------


def test_still_hanging_mass_reads_minus_mg_along_world_up(arm, truth):
    data = arm.new_data()
    rng = np.random.default_rng(1)
    for mode in ("dynamic", "quasi-static"):
        comp = Compensator(arm, truth, mode=mode)
        for q in rng.uniform(-np.pi, np.pi, (5, 6)):
            reading = comp.payload_reading(q, np.zeros(6), np.zeros(6))
            pin.framesForwardKinematics(arm.model, data, q)
            R = data.oMf[arm.sensor_frame_id].rotation
            F_world, T_world = R @ reading[:3], R @ reading[3:]
            assert np.allclose(F_world, [0, 0, -0.6 * 9.81], atol=1e-9)
            # torque about the sensor origin of the weight hanging at the centre of mass
            assert np.allclose(T_world, np.cross(R @ COM, [0, 0, -0.6 * 9.81]), atol=1e-9)


def test_quasi_static_path_equals_regressor_path(arm, truth):
    rng = np.random.default_rng(2)
    qs = Compensator(arm, truth, mode="quasi-static")
    for q in rng.uniform(-np.pi, np.pi, (20, 6)):
        expected = -(regressor(arm, q) @ truth.pi)
        # quasi-static ignores dq, ddq (paper's eq. 2-3)
        assert np.allclose(qs.payload_reading(q, np.ones(6), np.ones(6)), expected, atol=1e-12)


def _hand_newton_euler(arm, params, q, dq, ddq, gravity=True):
    """Wrench the sensor applies to the payload, from frame kinematics and eq. 1 written out."""
    data = arm.new_data()
    pin.forwardKinematics(arm.model, data, q, dq, ddq)
    pin.updateFramePlacements(arm.model, data)
    fid = arm.sensor_frame_id
    w = pin.getFrameVelocity(arm.model, data, fid, pin.LOCAL).angular
    acc = pin.getFrameClassicalAcceleration(arm.model, data, fid, pin.LOCAL)
    a_origin, alpha = acc.linear, acc.angular
    R = data.oMf[fid].rotation
    g_sensor = R.T @ arm.model.gravity.linear if gravity else np.zeros(3)
    m, c, I = params.mass_kg, params.com_sensor_m, params.inertia_com
    a_com = a_origin + np.cross(alpha, c) + np.cross(w, np.cross(w, c))
    F = m * (a_com - g_sensor)  # m a = m g + F_s   (eq. 1, no external force)
    T = np.cross(c, F) + I @ alpha + np.cross(w, I @ w)  # about the sensor origin
    return np.concatenate([F, T])


def test_regressor_path_matches_hand_newton_euler(arm, truth):
    rng = np.random.default_rng(3)
    comp = Compensator(arm, truth, mode="dynamic")
    q, dq, ddq = exciting_trajectory(rng, 50, 0.1, dq_max=3.0, ddq_max=20.0)
    for i in range(len(q)):
        expected = -_hand_newton_euler(arm, truth, q[i], dq[i], ddq[i])
        assert np.allclose(comp.payload_reading(q[i], dq[i], ddq[i]), expected, atol=1e-10)


def test_regressor_path_matches_rnea_with_the_payload_appended_as_a_body(arm, truth):
    """Independent of frameBodyRegressor: joint-force difference of two rnea calls."""
    from forcelfd.bench.payload import AppendedBody

    rng = np.random.default_rng(11)
    comp, ref = Compensator(arm, truth, mode="dynamic"), AppendedBody(arm, truth)
    q, dq, ddq = exciting_trajectory(rng, 30, 0.1, dq_max=3.0, ddq_max=20.0)
    w = rng.normal(size=(30, 6))
    for i in range(len(q)):
        state = (q[i], dq[i], ddq[i], w[i])
        assert np.allclose(comp.external(*state), ref.external(*state), atol=1e-10)


def test_quasi_static_and_dynamic_differ_by_the_inertial_term(arm, truth):
    rng = np.random.default_rng(4)
    dyn, qs = Compensator(arm, truth, "dynamic"), Compensator(arm, truth, "quasi-static")
    q, dq, ddq = exciting_trajectory(rng, 200, 0.01, dq_max=3.0, ddq_max=15.0)
    diffs = []
    for i in range(len(q)):
        diff = dyn.payload_reading(q[i], dq[i], ddq[i]) - qs.payload_reading(q[i])
        inertial = -_hand_newton_euler(arm, truth, q[i], dq[i], ddq[i], gravity=False)
        assert np.allclose(diff, inertial, atol=1e-10)
        diffs.append(diff)
    # on a fast trajectory the term the paper neglects is far above the sensor noise
    assert np.max(np.abs(diffs), axis=0)[:3].min() > 20 * NOISE[0]


# -- identification ------------------------------------------------------------------------


def test_static_identification_recovers_mass_com_and_bias(arm, truth):
    rng = np.random.default_rng(5)
    q = static_poses(rng, 12, 40)
    w = measure(arm, truth, q, np.zeros_like(q), np.zeros_like(q), rng)
    fit = identify(arm, q, None, None, w, mode="static")
    p = fit.params
    assert abs(p.mass_kg - 0.6) < 0.006  # 1 %
    assert np.linalg.norm(p.com_sensor_m - COM) < 1e-3  # 1 mm
    assert np.all(np.abs(p.bias - BIAS) < 4 * NOISE / math.sqrt(40))
    assert np.all(p.pi[4:] == 0)  # static mode does not estimate the inertia
    assert fit.condition_number < COND_MAX and fit.n_samples == 480 and fit.mode == "static"
    # the residual is the sensor noise, and the reported standard errors are honest
    assert np.all(np.abs(fit.residual_rms / NOISE - 1) < 0.15)
    assert abs(p.mass_kg - 0.6) < 5 * fit.param_std[0]
    assert np.all(np.abs(p.bias - BIAS) < 5 * fit.bias_std)
    summary = json.loads(json.dumps(fit.summary()))
    assert summary["params"]["mass_kg"] == p.mass_kg and summary["condition_number"] == fit.condition_number


def test_dynamic_identification_recovers_all_parameters(arm, truth, dynamic_fit):
    p = dynamic_fit.params
    assert abs(p.mass_kg - 0.6) < 0.006
    assert np.linalg.norm(p.com_sensor_m - COM) < 1e-3
    err_I = np.linalg.norm(p.inertia_com - truth.inertia_com) / np.linalg.norm(truth.inertia_com)
    assert err_I < 0.15
    assert p.physically_consistent()
    assert np.all(np.abs(dynamic_fit.residual_rms / NOISE - 1) < 0.15)
    assert np.all(np.abs(p.pi - truth.pi) < 5 * dynamic_fit.param_std + 1e-12)


def test_static_refuses_poses_with_one_sensor_orientation(arm, truth):
    rng = np.random.default_rng(6)
    q = np.tile(rng.uniform(-np.pi, np.pi, 6), (200, 1))
    w = measure(arm, truth, q, np.zeros_like(q), np.zeros_like(q), rng)
    with pytest.raises(IdentificationError, match="condition number") as e:
        identify(arm, q, None, None, w, mode="static")
    # the mass trades off against the force bias along gravity (sensor axes): named together
    assert any("*m " in part and "bias_F" in part for part in str(e.value).split(";"))
    # twelve poses within about 0.02 rad of one another: refused by default, and when forced
    # through, the fit's own standard errors show it could not be trusted
    q = np.repeat(q[:1] + rng.normal(0, 0.02, (12, 6)), 40, axis=0)
    w = measure(arm, truth, q, np.zeros_like(q), np.zeros_like(q), rng)
    with pytest.raises(IdentificationError, match=f"> {COND_MAX:g}"):
        identify(arm, q, None, None, w, mode="static")
    forced = identify(arm, q, None, None, w, mode="static", cond_max=1e6)
    assert forced.condition_number > COND_MAX and np.max(forced.param_std[1:4] / 0.6) > 1e-3
    # sensor z pointing straight down and turning about it: one orientation for gravity
    q = np.zeros((200, 6))
    q[:] = [0.4, -1.0, 1.2, -np.pi / 2 - 0.2, -np.pi / 2, 0.0]
    q[:, 5] = np.linspace(-np.pi, np.pi, 200)
    w = measure(arm, truth, q, np.zeros_like(q), np.zeros_like(q), rng)
    with pytest.raises(IdentificationError, match="ill-posed"):
        identify(arm, q, None, None, w, mode="static")


def test_dynamic_refuses_motion_that_does_not_excite_the_inertia(arm, truth):
    rng = np.random.default_rng(8)
    q, dq, ddq = exciting_trajectory(rng, 400, 0.01)
    q[:, 1:], dq[:, 1:], ddq[:, 1:] = q[0, 1:], 0.0, 0.0  # only the base turns
    w = measure(arm, truth, q, dq, ddq, rng)
    with pytest.raises(IdentificationError, match=r"I[xyz]{2}"):
        identify(arm, q, dq, ddq, w, mode="dynamic")


def test_identify_rejects_bad_input(arm):
    q = np.zeros((10, 6))
    w = np.zeros((10, 6))
    with pytest.raises(ConfigError, match="mode"):
        identify(arm, q, None, None, w, mode="fast")
    with pytest.raises(DataError, match=r"wrench_sensor must be a \(10, 6\)"):
        identify(arm, q, None, None, w[:9])
    bad = w.copy()
    bad[3, 2] = np.nan
    with pytest.raises(DataError, match=r"NaN or inf in rows \[3\]"):
        identify(arm, q, None, None, bad)
    with pytest.raises(DataError, match="dq must be"):
        identify(arm, q, None, None, w, mode="dynamic")
    with pytest.raises(DataError, match="record more poses"):
        identify(arm, q[:1], None, None, w[:1])


# -- compensation --------------------------------------------------------------------------


def test_compensation_leaves_noise_and_recovers_a_known_external_force(arm, truth, dynamic_fit):
    rng = np.random.default_rng(9)
    q, dq, ddq = exciting_trajectory(rng, 400, 0.01)
    # a constant 2 N world-frame push at a point of the box (sensor frame), e.g. the ball
    F_world, r_sensor = np.array([1.2, -0.5, -1.5]), np.array([0.03, 0.02, 0.07])
    data = arm.new_data()
    ext = np.empty((len(q), 6))
    for i in range(len(q)):
        pin.framesForwardKinematics(arm.model, data, q[i])
        F_s = data.oMf[arm.sensor_frame_id].rotation.T @ F_world
        ext[i] = np.concatenate([F_s, np.cross(r_sensor, F_s)])
    free = measure(arm, truth, q, dq, ddq, rng)
    loaded = measure(arm, truth, q, dq, ddq, rng, wrench_ext=ext)
    comp = Compensator(arm, dynamic_fit.params, mode="dynamic")
    res_free = np.array([comp.external(q[i], dq[i], ddq[i], free[i]) for i in range(len(q))])
    res_loaded = np.array([comp.external(q[i], dq[i], ddq[i], loaded[i]) - ext[i] for i in range(len(q))])
    for res in (res_free, res_loaded):
        rms = np.sqrt(np.mean(res**2, axis=0))
        assert np.all(rms < 1.2 * NOISE), rms
        assert np.all(np.abs(res.mean(axis=0)) < 4 * NOISE / math.sqrt(len(q)) + 0.2 * NOISE)


def test_quasi_static_compensation_is_exact_when_still(arm, truth):
    rng = np.random.default_rng(10)
    qs = Compensator(arm, truth, mode="quasi-static")
    q = rng.uniform(-np.pi, np.pi, (30, 6))
    w = measure(arm, truth, q, np.zeros_like(q), np.zeros_like(q), rng)
    res = np.array([qs.external(q[i], None, None, w[i]) for i in range(len(q))])
    assert np.all(np.sqrt(np.mean(res**2, axis=0)) < 1.5 * NOISE)


def test_compensator_rejects_bad_input_in_one_line(arm, truth):
    comp = Compensator(arm, truth)
    z = np.zeros(6)
    with pytest.raises(DataError, match="non-finite q") as e:
        comp.external(np.array([0, np.nan, 0, 0, 0, 0.0]), z, z, z)
    assert "\n" not in str(e.value)
    with pytest.raises(DataError, match="non-finite wrench_sensor"):
        comp.external(z, z, z, np.array([np.inf, 0, 0, 0, 0, 0]))
    with pytest.raises(DataError, match="expected 6, got 5") as e:
        comp.external(z[:5], z, z, z)
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="mode"):
        Compensator(arm, truth, mode="static")


# -- parameters and the acceleration estimate ----------------------------------------------


def test_params_properties_round_trip_and_validation(truth):
    assert truth.mass_kg == 0.6
    assert np.allclose(truth.com_sensor_m, COM, atol=1e-15)
    box = pin.Inertia.FromBox(0.6, 0.10, 0.08, 0.06).inertia
    assert np.allclose(truth.inertia_com, box, atol=1e-15)
    assert truth.physically_consistent()
    back = PayloadParams.from_dict(json.loads(json.dumps(truth.to_dict())))
    assert back == truth
    with pytest.raises(ConfigError, match="pi must be 10 finite"):
        PayloadParams(pi=[1.0] * 9)
    with pytest.raises(ConfigError, match="pi must be 10 finite"):
        PayloadParams(pi=[np.nan] + [0.0] * 9)
    with pytest.raises(ConfigError, match="mass must be >= 0"):
        PayloadParams(pi=[-1.0] + [0.0] * 9)
    with pytest.raises(ConfigError, match="'pi'"):
        PayloadParams.from_dict({"bias": [0] * 6})
    with pytest.raises(ConfigError, match="not numbers"):
        PayloadParams.from_dict({"pi": ["a"] * 10})
    # a rod with one principal moment larger than the other two together is no rigid body
    assert not PayloadParams.from_inertia(0.5, [0, 0, 0.05], np.diag([1e-3, 1e-4, 1e-4])).physically_consistent()


def test_acceleration_estimator_backward_difference_bound():
    est = AccelerationEstimator(6)
    dt_ns, w = 1_000_000, 2 * np.pi * 1.5
    freq = w * np.arange(1, 7) / 3
    errs = []
    for k in range(500):
        t = k * dt_ns * 1e-9
        ddq = est.update(np.sin(freq * t), k * dt_ns)
        if k == 0:
            assert np.all(ddq == 0)
        else:
            errs.append(np.abs(ddq - freq * np.cos(freq * t)))
    # backward difference error <= dt/2 * max|d3q/dt3| = dt/2 * freq^3
    assert np.all(np.max(errs, axis=0) <= 0.5e-3 * freq**2 * freq)
    assert np.array_equal(est.update(np.ones(6), 499 * dt_ns), ddq)  # repeated timestamp: previous estimate
    est.reset()
    assert np.all(est.update(np.ones(6), 0) == 0)


def test_finite_difference_ddq_noise_is_removed_by_the_low_pass_that_follows(arm, truth):
    """The loop differentiates dq; compensation is linear, so the low-pass after it removes the
    difference noise.  Reference: the same low-pass on the compensation with the exact ddq."""
    from scipy import signal

    rng = np.random.default_rng(12)
    q, dq, ddq = exciting_trajectory(rng, 1500, 0.001)
    w = measure(arm, truth, q, dq, ddq, rng)
    dq_meas = dq + rng.normal(0, 2e-4, dq.shape)  # velocity noise of the arm's own estimate
    comp, est = Compensator(arm, truth, "dynamic"), AccelerationEstimator(6)
    ddq_fd = np.array([est.update(dq_meas[i], i * 1_000_000) for i in range(len(q))])
    raw_fd = np.array([comp.external(q[i], dq_meas[i], ddq_fd[i], w[i]) for i in range(len(q))])
    raw_exact = np.array([comp.external(q[i], dq[i], ddq[i], w[i]) for i in range(len(q))])
    taps = signal.firwin(77, 7.5, fs=1000.0)
    keep = slice(200, None)  # after the filter's start-up
    rms = lambda x: np.sqrt(np.mean(signal.lfilter(taps, 1.0, x, axis=0)[keep] ** 2, axis=0))
    unfiltered = np.sqrt(np.mean(raw_fd[keep] ** 2, axis=0))
    assert np.all(unfiltered[:3] > 2 * NOISE[:3])  # the difference noise is real before the filter
    assert np.all(rms(raw_fd) < 1.5 * rms(raw_exact) + 0.2 * NOISE)
