"""The arm model: UR5 from example-robot-data, as a Pinocchio model with a wrist sensor frame.

example-robot-data 6.x installs URDFs and meshes under its cmeel prefix and has no Python
loader, so we find the file through the installed distribution's file list.  The same URDF
is the one source of truth for the MuJoCo world (``forcelfd.tasks``), so kinematics and
inertias agree between the two engines.

The UR5 stands in for the paper's 6-DoF Staubli RX60.

Sensor frame ``wrist_sensor``: placed exactly at the flange frame ``tool0`` (identity
offset), attached to ``wrist_3_joint``.  Its z axis points out of the flange, away from the
arm; x and y are those of ``tool0``.  A wrench ``wrench_sensor`` is expressed in this frame,
at its origin, as ``[Fx, Fy, Fz, Tx, Ty, Tz]`` in N and N m.  A real sensor mounted with an
offset or rotation is described by ``SensorMount``.
"""

from __future__ import annotations

import functools
import importlib.metadata
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ModelError

URDF_RELPATH = "robots/ur_description/urdf/ur5_robot.urdf"
SENSOR_FRAME = "wrist_sensor"
FLANGE_FRAME = "tool0"
JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)


@dataclass(frozen=True)
class SensorMount:
    """Placement of the sensor frame relative to the flange frame ``tool0``.

    ``xyz_m``: translation in metres, expressed in ``tool0``.
    ``rpy_rad``: roll-pitch-yaw (XYZ fixed axes, URDF convention) of the sensor frame in ``tool0``.
    The default is the identity: the sensor frame is the flange frame.
    """

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ("xyz_m", "rpy_rad"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ModelError(f"SensorMount.{name} must be 3 finite numbers, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class ArmModel:
    """A Pinocchio model plus the ids the toolkit needs."""

    model: object  # pinocchio.Model
    sensor_frame_id: int
    flange_frame_id: int
    urdf_path: Path
    mount: SensorMount = field(default_factory=SensorMount)

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def q_lower(self) -> np.ndarray:
        return np.array(self.model.lowerPositionLimit)

    @property
    def q_upper(self) -> np.ndarray:
        return np.array(self.model.upperPositionLimit)

    @property
    def dq_max(self) -> np.ndarray:
        return np.array(self.model.velocityLimit)

    def new_data(self):
        return self.model.createData()


def example_robot_data_root() -> Path:
    """The folder holding example-robot-data's ``robots/`` tree."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as err:
        raise ModelError(
            "example-robot-data is not installed; install forcelfd with its dependencies (pip install -e .)"
        ) from err
    for f in dist.files or ():
        s = str(f).replace("\\", "/")
        if s.endswith(URDF_RELPATH):
            path = Path(dist.locate_file(f))
            return Path(str(path)[: -len(URDF_RELPATH)])
    raise ModelError(
        f"example-robot-data {dist.version} has no {URDF_RELPATH}; install example-robot-data>=4.1"
    )


def ur5_urdf_path() -> Path:
    path = example_robot_data_root() / URDF_RELPATH
    if not path.is_file():
        raise ModelError(f"UR5 URDF missing at {path}; reinstall example-robot-data")
    return path


@functools.lru_cache(maxsize=4)
def load_arm(mount: SensorMount = SensorMount()) -> ArmModel:
    """Build the UR5 Pinocchio model with a ``wrist_sensor`` frame at the given mount.

    The model is cached per mount: treat it as read-only and make your own ``Data``.
    """
    import pinocchio as pin

    path = ur5_urdf_path()
    try:
        model = pin.buildModelFromUrdf(str(path))
    except Exception as err:  # pinocchio raises plain RuntimeError/ValueError
        raise ModelError(f"could not build the UR5 model from {path}: {err}") from err
    flange = model.getFrameId(FLANGE_FRAME)
    if flange >= model.nframes:
        raise ModelError(f"{path} has no frame {FLANGE_FRAME!r}")
    fl = model.frames[flange]
    offset = pin.SE3(pin.rpy.rpyToMatrix(*mount.rpy_rad), np.asarray(mount.xyz_m, dtype=float))
    frame = pin.Frame(
        SENSOR_FRAME,
        fl.parentJoint,
        flange,
        fl.placement * offset,
        pin.FrameType.OP_FRAME,
    )
    sensor = model.addFrame(frame)
    return ArmModel(model=model, sensor_frame_id=sensor, flange_frame_id=flange, urdf_path=path, mount=mount)


def wrench_in_base(wrench_sensor, R_world_sensor) -> np.ndarray:
    """A sensor-frame wrench re-expressed in base (world) axes about the same point, the sensor
    origin.  ``wrench_sensor``: (6,) or (T, 6); ``R_world_sensor``: (3, 3) or (T, 3, 3).

    The paper's inputs are "the sensed forces and torques in the robot's frame": Fz is then the
    vertical force (the ball's weight) and Tx, Ty the torques it makes about horizontal axes.
    """
    w = np.asarray(wrench_sensor, dtype=float)
    R = np.asarray(R_world_sensor, dtype=float)
    if w.ndim == 1:
        return np.concatenate([R @ w[:3], R @ w[3:]])
    if R.ndim == 2:
        return np.concatenate([w[:, :3] @ R.T, w[:, 3:] @ R.T], axis=1)
    return np.concatenate([np.einsum("tij,tj->ti", R, w[:, :3]), np.einsum("tij,tj->ti", R, w[:, 3:])], axis=1)


def sensor_rotations(arm: ArmModel, q) -> np.ndarray:
    """(T, 3, 3) ``R_world_sensor`` for joint positions ``q`` (T, 6) by Pinocchio forward kinematics."""
    import pinocchio as pin

    q = np.atleast_2d(np.asarray(q, dtype=float))
    data = arm.new_data()
    out = np.empty((len(q), 3, 3))
    for i, qi in enumerate(q):
        pin.forwardKinematics(arm.model, data, qi)
        out[i] = pin.updateFramePlacement(arm.model, data, arm.sensor_frame_id).rotation
    return out
