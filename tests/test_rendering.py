"""Force rendering: rotation, scaling, norm clamps, rate limits and the engage ramp, exactly."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from forcelfd.errors import ConfigError
from forcelfd.rendering import ForceRenderer, RenderConfig

NO_LIMITS = dict(max_force_n=1e9, max_torque_nm=1e9, max_force_rate_n_s=1e12, max_torque_rate_nm_s=1e12, ramp_s=0.0)


def test_rotation_and_scale_against_scipy():
    R = Rotation.from_euler("zyx", [0.3, -1.1, 2.0]).as_matrix()
    w = np.array([1.0, -2.0, 3.0, 0.1, 0.2, -0.3])
    r = ForceRenderer(RenderConfig(force_scale=0.5, torque_scale=2.0, **NO_LIMITS))
    out = r.render(w, R, active=True)
    rot = Rotation.from_matrix(R)
    np.testing.assert_allclose(out[:3], 0.5 * rot.apply(w[:3]), rtol=0, atol=1e-14)
    np.testing.assert_allclose(out[3:], 2.0 * rot.apply(w[3:]), rtol=0, atol=1e-14)


def test_norm_clamp_keeps_direction():
    cfg = dict(NO_LIMITS, max_force_n=5.0, max_torque_nm=0.1)
    r = ForceRenderer(RenderConfig(**cfg))
    w = np.array([30.0, 40.0, 0.0, 0.0, 0.3, 0.4])  # |F| = 50, |T| = 0.5
    out = r.render(w, np.eye(3), active=True)
    np.testing.assert_allclose(out, [3.0, 4.0, 0.0, 0.0, 0.06, 0.08], rtol=0, atol=1e-15)
    assert r.clamped
    small = r.render(np.array([1.0, 0, 0, 0, 0, 0.01]), np.eye(3), active=True)
    np.testing.assert_array_equal(small, [1.0, 0, 0, 0, 0, 0.01])
    assert not r.clamped


def test_rate_limit_is_exact_per_cycle():
    cfg = dict(NO_LIMITS, max_force_rate_n_s=200.0, max_torque_rate_nm_s=5.0)  # 0.2 N, 0.005 N m per ms
    r = ForceRenderer(RenderConfig(**cfg))
    target = np.array([0.0, 3.0, 4.0, 0.0, 0.0, 0.012])  # |dF| direction (0, .6, .8)
    outs = np.array([r.render(target, np.eye(3), True) for _ in range(30)])
    steps = np.diff(np.vstack([np.zeros(6), outs]), axis=0)
    f_step = np.linalg.norm(steps[:, :3], axis=1)
    np.testing.assert_allclose(f_step[:25], 0.2, rtol=1e-12)  # 5 N at 0.2 N per cycle
    np.testing.assert_allclose(outs[24], target[:3].tolist() + outs[24, 3:].tolist(), atol=1e-12)
    assert np.all(f_step[25:] == 0)
    np.testing.assert_allclose(np.abs(steps[:2, 5]), 0.005, rtol=1e-12)
    np.testing.assert_allclose(outs[2, 5], 0.012)  # 0.005 + 0.005 + 0.002
    np.testing.assert_allclose(outs[:, :3] / np.linalg.norm(outs[:, :3], axis=1, keepdims=True),
                               np.tile([0, 0.6, 0.8], (30, 1)), atol=1e-12)  # direction kept


def test_engage_ramp_rises_linearly_over_half_a_second():
    r = ForceRenderer(RenderConfig(max_force_rate_n_s=1e9, max_torque_rate_nm_s=1e9, ramp_s=0.5))
    w = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    outs = np.array([r.render(w, np.eye(3), True)[2] for _ in range(600)])
    np.testing.assert_allclose(outs[:500], 2.0 * np.arange(1, 501) / 500, rtol=1e-12)
    assert np.all(outs[500:] == 2.0)


def test_zero_at_once_when_inactive_and_ramp_restarts():
    r = ForceRenderer(RenderConfig(ramp_s=0.01, max_force_rate_n_s=1e9))
    w = np.array([1.0, 2.0, 2.0, 0.01, 0.0, 0.0])
    for _ in range(20):
        r.render(w, np.eye(3), True)
    assert np.linalg.norm(r.output[:3]) == pytest.approx(3.0)
    out = r.render(w, np.eye(3), active=False)
    assert np.all(out == 0.0) and np.all(r.output == 0.0)  # exactly zero, no rate limit
    again = r.render(w, np.eye(3), True)
    np.testing.assert_allclose(again[:3], w[:3] / 10, rtol=1e-12)  # ramp from 1/10 again


def test_nonfinite_input_renders_zero():
    r = ForceRenderer()
    out = r.render(np.array([np.nan, 0, 0, 0, 0, 0]), np.eye(3), True)
    assert np.all(out == 0.0)


def test_output_never_leaves_the_clamp_balls(rng):
    r = ForceRenderer(RenderConfig(max_force_n=4.0, max_torque_nm=0.1, ramp_s=0.05))
    for _ in range(2000):
        out = r.render(rng.normal(size=6) * [20, 20, 20, 1, 1, 1], Rotation.random(random_state=rng).as_matrix(),
                       active=bool(rng.random() > 0.02))
        assert np.linalg.norm(out[:3]) <= 4.0 + 1e-12 and np.linalg.norm(out[3:]) <= 0.1 + 1e-12


def test_bad_config():
    with pytest.raises(ConfigError, match="max_force_n"):
        RenderConfig(max_force_n=float("nan"))
    with pytest.raises(ConfigError, match="dt_s"):
        RenderConfig(dt_s=0)
