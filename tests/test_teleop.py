"""Teleoperation mapping: clutch, scaling, differential IK within limits, checked with
Pinocchio forward kinematics of the joint targets the mapping produces."""

import numpy as np
import pinocchio as pin
import pytest

from forcelfd.errors import ConfigError, DataError
from forcelfd.interfaces import HapticState
from forcelfd.robot import load_arm
from forcelfd.teleop import (
    TeleopConfig,
    TeleopMapping,
    compiled_available,
    joint_velocity_action,
    next_target_action,
)

Q0 = np.array([0.2, -1.3, 1.6, -1.9, -1.57, 0.3])
# haptic base turned 90 deg about world z and tilted: device axes are not world axes
R_WD = pin.rpy.rpyToMatrix(0.2, -0.1, np.pi / 2)


@pytest.fixture(scope="module")
def arm():
    return load_arm()


@pytest.fixture(params=[False, True], ids=["python", "compiled"])
def compiled(request):
    """Each behaviour test runs on both steps (forcelfd._ikstep is built by the install)."""
    if request.param:
        assert compiled_available(), "forcelfd._ikstep is not built: pip install -e . needs a C++ compiler"
    return request.param


def rot(w):
    return pin.exp3(np.asarray(w, dtype=float))


def handle(p=(0.0, 0.0, 0.0), R=None, pressed=True):
    return HapticState(0, np.asarray(p, float), np.eye(3) if R is None else R, buttons=1 if pressed else 0)


def ee_pose(arm, q):
    data = arm.new_data()
    pin.framesForwardKinematics(arm.model, data, q)
    oMf = data.oMf[arm.sensor_frame_id]
    return oMf.translation.copy(), oMf.rotation.copy()


def run(tm, h, q, n):
    """``n`` cycles with the same handle state; the arm tracks its target exactly."""
    cmds = []
    for _ in range(n):
        cmds.append(tm.step(h, q))
        q = cmds[-1].q_target
    return cmds


def test_handle_translation_moves_end_effector_by_scaled_displacement_in_world_axes(arm, compiled):
    tm = TeleopMapping(arm, TeleopConfig(position_scale=0.5, R_world_device=R_WD), compiled=compiled)
    p0, R0 = ee_pose(arm, Q0)
    run(tm, handle((0.1, 0.2, 0.3)), Q0, 1)  # press: references taken
    d = np.array([0.002, -0.001, 0.0015])
    cmds = run(tm, handle(np.array([0.1, 0.2, 0.3]) + d), Q0, 25)
    p, R = ee_pose(arm, cmds[-1].q_target)
    assert np.linalg.norm(p - (p0 + 0.5 * R_WD @ d)) < 1e-6
    assert np.linalg.norm(pin.log3(R @ R0.T)) < 1e-6


def test_handle_rotation_rotates_end_effector_about_the_mapped_axis(arm, compiled):
    axis, angle = np.array([0.0, 0.6, 0.8]), 0.2
    for frame in ("world", "sensor"):
        cfg = TeleopConfig(rotation_scale=0.5, R_world_device=R_WD, rotation_frame=frame)
        tm = TeleopMapping(arm, cfg, compiled=compiled)
        p0, R0 = ee_pose(arm, Q0)
        R_h0 = pin.rpy.rpyToMatrix(0.3, 0.1, -0.2)
        run(tm, handle(R=R_h0), Q0, 1)
        if frame == "world":  # rotation about a device-base axis, seen about R_WD @ axis in the world
            R_h = pin.exp3(angle * axis) @ R_h0
            expected = pin.exp3(0.5 * angle * (R_WD @ axis)) @ R0
        else:  # rotation about a handle axis, applied about the same sensor axis
            R_h = R_h0 @ pin.exp3(angle * axis)
            expected = R0 @ pin.exp3(0.5 * angle * axis)
        cmds = run(tm, handle(R=R_h), Q0, 80)
        p, R = ee_pose(arm, cmds[-1].q_target)
        assert np.linalg.norm(pin.log3(R @ expected.T)) < 1e-6, frame
        assert np.linalg.norm(p - p0) < 1e-6, frame


def test_released_clutch_holds_the_target(arm, compiled):
    tm = TeleopMapping(arm, compiled=compiled)
    cmds = run(tm, handle((0.0, 0.0, 0.0)), Q0, 1) + run(tm, handle((0.01, 0.0, 0.0)), Q0, 20)
    held = cmds[-1].q_target
    for k in range(50):
        c = tm.step(handle((0.05 * np.sin(k), 0.02, -0.03), rot([0.1 * k, 0, 0]), pressed=False), held)
        assert np.array_equal(c.q_target, held) and not c.engaged
        assert np.array_equal(c.dq_cmd, np.zeros(6))
    assert not tm.engaged


def test_reindexing_continues_from_the_held_pose_without_a_jump(arm, compiled):
    tm = TeleopMapping(arm, TeleopConfig(position_scale=0.5), compiled=compiled)
    d = np.array([0.0, 0.004, 0.0])
    run(tm, handle((0.0, 0.0, 0.0)), Q0, 1)
    q_held = run(tm, handle(d), Q0, 30)[-1].q_target
    p_held, _ = ee_pose(arm, q_held)
    run(tm, handle((0.0, 0.0, 0.0), pressed=False), q_held, 10)  # move the handle back, released
    first = tm.step(handle((0.0, 0.0, 0.0)), q_held)  # press again: new references, no motion
    assert np.max(np.abs(first.q_target - q_held)) < 1e-12
    q_end = run(tm, handle(d), q_held, 30)[-1].q_target
    p_end, _ = ee_pose(arm, q_end)
    assert np.linalg.norm(p_end - (p_held + 0.5 * d)) < 1e-6


def test_large_step_respects_velocity_limit_and_keeps_the_direction(arm, compiled):
    cfg = TeleopConfig(velocity_limit_fraction=0.3)
    tm = TeleopMapping(arm, cfg, compiled=compiled)
    limit = 0.3 * arm.dq_max
    run(tm, handle((0.0, 0.0, 0.0)), Q0, 1)
    target = handle((0.25, -0.2, 0.15), rot([0.0, 0.0, 0.8]))
    # the unclamped damped least-squares step, computed here with numpy's lstsq on the
    # augmented system [J; damping I] dq = [v; 0], which has the same solution
    J = pin.computeFrameJacobian(arm.model, arm.new_data(), Q0, arm.sensor_frame_id, pin.LOCAL_WORLD_ALIGNED)
    cmds = run(tm, target, Q0, 300)
    v = cmds[0].pose_error * (cfg.ik_gain / cfg.dt_s)
    free = np.linalg.lstsq(np.vstack([J, cfg.ik_damping * np.eye(6)]), np.concatenate([v, np.zeros(6)]), rcond=None)[0]
    first = cmds[0].dq_cmd
    assert cmds[0].saturated
    assert abs(first @ free / np.linalg.norm(first) / np.linalg.norm(free) - 1) < 1e-12
    assert np.isclose(np.max(np.abs(first) / limit), 1.0, rtol=1e-12)
    dq = np.array([c.dq_cmd for c in cmds])
    assert np.all(np.abs(dq) <= limit)  # exactly, no tolerance
    recorded = joint_velocity_action(np.array([c.q_target for c in cmds]), cfg.dt_s, q_prev=Q0)
    assert np.all(np.abs(recorded) <= limit * (1 + 1e-9))
    assert np.allclose(recorded, dq, rtol=0, atol=1e-9)


def test_joint_limits_are_never_exceeded(arm, compiled):
    margin = 0.05
    tm = TeleopMapping(arm, TeleopConfig(rotation_frame="sensor", joint_limit_margin_rad=margin), compiled=compiled)
    lo, hi = arm.q_lower + margin, arm.q_upper - margin
    q = Q0.copy()
    q[5] = hi[5] - 0.2  # the last joint turns the sensor about its own z axis
    tm.reset(q)
    run(tm, handle(), q, 1)
    cmds = run(tm, handle(R=rot([0.0, 0.0, 1.0])), q, 400)  # asks for +1 rad on joint 6
    qs = np.array([c.q_target for c in cmds])
    assert np.all(qs >= lo) and np.all(qs <= hi)
    assert qs[-1, 5] == hi[5]  # stopped at the margin
    # random wild handle motion from random starts: never outside the shrunk limits
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(lo, hi)
        tm.reset(q)
        for k in range(200):
            p = rng.normal(0, 0.5, 3)
            c = tm.step(handle(p, rot(rng.normal(0, 1.0, 3)), pressed=k % 50 != 0), q)
            q = c.q_target
            assert np.all(q >= lo) and np.all(q <= hi)


def test_start_outside_the_margin_moves_only_inwards(arm, compiled):
    tm = TeleopMapping(arm, TeleopConfig(rotation_frame="sensor", joint_limit_margin_rad=0.1), compiled=compiled)
    q = Q0.copy()
    q[5] = arm.q_upper[5] - 0.01  # inside the hard limit, outside the margin
    tm.reset(q)
    run(tm, handle(), q, 1)
    cmds = run(tm, handle(R=rot([0.0, 0.0, 0.5])), q, 50)
    assert all(c.q_target[5] <= q[5] for c in cmds)  # no jump, no step outwards


def test_non_finite_or_misshapen_handle_raises_and_keeps_state(arm, compiled):
    tm = TeleopMapping(arm, compiled=compiled)
    run(tm, handle(), Q0, 5)
    before = tm.q_target
    with pytest.raises(DataError, match="handle pose has NaN"):
        tm.step(handle((np.nan, 0.0, 0.0)), Q0)
    R = np.eye(3)
    R[1, 1] = np.inf
    with pytest.raises(DataError, match="handle pose has NaN"):
        tm.step(handle(R=R), Q0)
    with pytest.raises(DataError, match=r"p \(3,\)"):
        tm.step(handle((0.0, 0.0)), Q0)
    with pytest.raises(DataError, match="q has NaN"):
        tm.step(handle(), np.full(6, np.nan))
    assert np.array_equal(tm.q_target, before) and tm.engaged
    assert np.max(np.abs(tm.step(handle(), Q0).q_target - before)) < 1e-12


@pytest.mark.parametrize("frame", ["world", "sensor"])
def test_the_compiled_step_agrees_with_the_python_step(arm, frame):
    """The two implementations of the step, fed the same random handle walk (clutch presses and
    releases, saturating speeds, a start outside the margin): every output agrees to 1e-12
    and the flags exactly, over 3000 cycles, each integrating its own previous target."""
    assert compiled_available(), "forcelfd._ikstep is not built: pip install -e . needs a C++ compiler"
    cfg = TeleopConfig(position_scale=1.5, rotation_scale=0.7, R_world_device=R_WD, rotation_frame=frame)
    py, cc = TeleopMapping(arm, cfg), TeleopMapping(arm, cfg, compiled=True)
    assert cc.compiled and not py.compiled
    q = Q0.copy()
    q[5] = arm.q_upper[5] - 0.01  # outside the 0.05 rad margin: inwards only
    py.reset(q)
    cc.reset(q)
    rng = np.random.default_rng(3)
    p, w = np.zeros(3), np.zeros(3)
    diff, saturated, engaged = 0.0, 0, 0
    for k in range(3000):
        p += rng.normal(0, 0.0005, 3)
        w += rng.normal(0, 0.003, 3)
        h = handle(p.copy(), rot(w), pressed=(k // 400) % 3 != 2)
        a, b = py.step(h, q), cc.step(h, q)
        for name in ("q_target", "dq_cmd", "p_world_target", "R_world_target", "pose_error"):
            diff = max(diff, float(np.max(np.abs(getattr(a, name) - getattr(b, name)))))
        assert (a.saturated, a.engaged) == (b.saturated, b.engaged)
        diff = max(diff, abs(a.tracking_error_rad - b.tracking_error_rad))
        saturated += a.saturated
        engaged += a.engaged
        q = a.q_target
    assert diff < 1e-12
    assert engaged == 2200 and 100 < saturated < engaged  # both regimes exercised (clutch released 800 cycles)


def test_the_compiled_step_refuses_joints_it_does_not_build():
    model = pin.Model()
    j = model.addJoint(0, pin.JointModelRevoluteUnaligned(np.array([0.0, 0.6, 0.8])), pin.SE3.Identity(), "j1")
    model.addJointFrame(j)
    fid = model.addFrame(pin.Frame("s", j, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))

    class OneJoint:  # the ArmModel attributes TeleopMapping reads
        sensor_frame_id = fid
        q_lower, q_upper, dq_max = np.array([-3.0]), np.array([3.0]), np.array([2.0])

    OneJoint.model = model
    assert TeleopMapping(OneJoint()).q_target is None  # the Python step takes any joint
    with pytest.raises(ConfigError, match="revolute X/Y/Z joints; joint 'j1' is JointModelRevoluteUnaligned"):
        TeleopMapping(OneJoint(), compiled=True)


def test_config_is_validated():
    with pytest.raises(ConfigError, match="rotation"):
        TeleopConfig(R_world_device=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ConfigError, match="position_scale"):
        TeleopConfig(position_scale=0.0)
    with pytest.raises(ConfigError, match="rotation_frame"):
        TeleopConfig(rotation_frame="device")
    with pytest.raises(ConfigError, match="velocity_limit_fraction"):
        TeleopConfig(velocity_limit_fraction=1.5)
    with pytest.raises(ConfigError, match="clutch_bit"):
        TeleopConfig(clutch_bit=40)


def test_clutch_bit_selects_the_button(arm, compiled):
    tm = TeleopMapping(arm, TeleopConfig(clutch_bit=2), compiled=compiled)
    h = handle((0.01, 0.0, 0.0))
    h.buttons = 0b011
    assert not tm.step(h, Q0).engaged
    h.buttons = 0b100
    assert tm.step(h, Q0).engaged


def test_recorded_actions():
    q = np.array([[0.0, 1.0], [0.001, 1.0], [0.003, 0.998]])
    dq = joint_velocity_action(q, 0.001)
    assert np.allclose(dq, [[0, 0], [1, 0], [2, -2]], atol=1e-9)
    assert np.allclose(joint_velocity_action(q, 0.001, q_prev=[-0.001, 1.0])[0], [1, 0], atol=1e-9)
    now, nxt = next_target_action(q)
    assert np.array_equal(now, q[:2]) and np.array_equal(nxt, q[1:])
    with pytest.raises(DataError):
        next_target_action(q[:1])
    with pytest.raises(ConfigError):
        joint_velocity_action(q, 0.0)
