"""The arm model: UR5 from example-robot-data with the wrist sensor frame at the flange."""

import numpy as np
import pinocchio as pin

from forcelfd.robot import FLANGE_FRAME, SENSOR_FRAME, SensorMount, load_arm, ur5_urdf_path


def test_urdf_found_in_installed_package():
    p = ur5_urdf_path()
    assert p.name == "ur5_robot.urdf" and p.is_file()


def test_sensor_frame_coincides_with_flange():
    arm = load_arm()
    assert arm.model.frames[arm.sensor_frame_id].name == SENSOR_FRAME
    assert arm.model.frames[arm.flange_frame_id].name == FLANGE_FRAME
    data = arm.new_data()
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 6)
        pin.framesForwardKinematics(arm.model, data, q)
        assert np.allclose(data.oMf[arm.sensor_frame_id].homogeneous, data.oMf[arm.flange_frame_id].homogeneous, atol=1e-12)


def test_mount_offset_is_applied_in_flange_frame():
    mount = SensorMount(xyz_m=(0.0, 0.0, 0.05), rpy_rad=(0.0, 0.0, np.pi / 2))
    arm = load_arm(mount)
    data = arm.new_data()
    q = np.array([0.3, -1.2, 1.1, -0.4, 0.7, 0.2])
    pin.framesForwardKinematics(arm.model, data, q)
    oMf = data.oMf[arm.flange_frame_id]
    oMs = data.oMf[arm.sensor_frame_id]
    rel = oMf.inverse() * oMs
    assert np.allclose(rel.translation, [0, 0, 0.05], atol=1e-12)
    assert np.allclose(rel.rotation, pin.rpy.rpyToMatrix(0, 0, np.pi / 2), atol=1e-12)


def test_limits_are_the_urdf_ones():
    arm = load_arm()
    assert arm.nq == 6
    assert np.allclose(arm.dq_max, [3.15, 3.15, 3.15, 3.2, 3.2, 3.2])
    assert np.allclose(arm.q_upper[2], np.pi)
