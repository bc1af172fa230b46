"""Sessions as ROS 2 MCAP files: standard messages, CDR-encoded, on epoch times (docs/export.md).

``forcelfd export SESSIONS --format ros2 --out DIR`` writes ``DIR/NAME.mcap`` per session,
profile ``ros2``, schemas ``ros2msg`` and messages ``cdr`` (what ``rosbags``, ``ros2 bag`` with
the MCAP plugin and Foxglove read with no custom code):

=========================  ================================  ===================================
topic                      type                              from the cycle record
=========================  ================================  ===================================
``/wrench/raw``            geometry_msgs/msg/WrenchStamped   ``wrench_raw`` (frame ``wrist_sensor``)
``/wrench/filtered``       geometry_msgs/msg/WrenchStamped   ``wrench_filtered``
``/wrench/external``       geometry_msgs/msg/WrenchStamped   ``wrench_ext``
``/joint_states``          sensor_msgs/msg/JointState        ``q``, ``dq`` (the model's joint names)
``/joint_command``         sensor_msgs/msg/JointState        ``q_cmd``, ``dq_cmd``
``/handle/pose``           geometry_msgs/msg/PoseStamped     ``p_device_handle``, ``R_device_handle``
``/wrench/external/arrow`` visualization_msgs/msg/Marker    ``wrench_ext``'s force as an arrow (2 cm per N)
``/handle/force``          geometry_msgs/msg/WrenchStamped   ``force_cmd_device`` (frame ``haptic_device``)
``/tf``                    tf2_msgs/msg/TFMessage            each moving link from Pinocchio's forward kinematics of ``q``
``/tf_static``             tf2_msgs/msg/TFMessage            the fixed links, ``wrist_sensor`` on ``tool0``, ``haptic_device``
``/robot_description``     std_msgs/msg/String               the arm's URDF (once)
``/events``                std_msgs/msg/String               each event as JSON
=========================  ================================  ===================================

Every stamp, log and publish time is epoch nanoseconds: the record's loop-clock time plus the
offset from the session's wall-clock reference (``clock.epoch_ns`` and ``clock.monotonic_ns``,
recorded by wall-clock sessions since this export exists), else, for simulated sessions and
older files, the file's modification time taken as the last record's time
(:func:`epoch_offset_ns`; the file's ``forcelfd.time`` metadata says which).  Metadata records
repeat the session's, a text value as itself and other values as JSON.

Messages are built and serialised by ``rosbags`` (its ROS 2 Humble type store; ``pip install
"forcelfd[ros2]"``) and written by ``mcap``; the session file itself is left as it is.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .jsonio import json_default

SENSOR_FRAME = "wrist_sensor"
DEVICE_FRAME = "haptic_device"
WORLD_FRAME = "world"
WRENCH_TOPICS = {"/wrench/raw": "wrench_raw", "/wrench/filtered": "wrench_filtered", "/wrench/external": "wrench_ext"}
TYPES = {
    "wrench": "geometry_msgs/msg/WrenchStamped",
    "joints": "sensor_msgs/msg/JointState",
    "pose": "geometry_msgs/msg/PoseStamped",
    "tf": "tf2_msgs/msg/TFMessage",
    "string": "std_msgs/msg/String",
    "marker": "visualization_msgs/msg/Marker",
}
ARROW_M_PER_N = 0.02  # the force arrow's length per newton (the live view's too)


def _typestore():
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as err:
        raise ConfigError('export to ROS 2 needs rosbags: pip install "forcelfd[ros2]"') from err
    return get_typestore(Stores.ROS2_HUMBLE)


def epoch_offset_ns(reader) -> tuple[int, str]:
    """(offset, source): epoch time = record ``t_ns`` + offset.  ``source`` is
    ``"recorded"`` (the session's wall-clock reference) or ``"file modification time"``."""
    clock = reader.metadata.get("clock", {})
    epoch, mono = clock.get("epoch_ns"), clock.get("monotonic_ns")
    if isinstance(epoch, int) and isinstance(mono, int) and clock.get("kind") == "wall":
        return epoch - mono, "recorded"
    t = reader.records["t_ns"]
    last = int(t[-1]) if len(t) else 0
    return os.stat(reader.path).st_mtime_ns - last, "file modification time"


class Kinematics:
    """Pinocchio forward kinematics as ROS transforms: each link on its parent link."""

    def __init__(self, arm):
        import pinocchio as pin

        self.pin, self.model = pin, arm.model
        self.data = arm.model.createData()
        m = arm.model
        bodies = {i for i, f in enumerate(m.frames) if f.type == pin.FrameType.BODY}
        keep = bodies | {arm.sensor_frame_id}
        self.root = next(i for i in sorted(bodies))  # the URDF's root link ("world" here)
        self.pairs_moving, self.pairs_fixed = [], []
        for i in sorted(keep - {self.root}):
            p = m.frames[i].parentFrame
            while p not in keep and p != 0:
                p = m.frames[p].parentFrame
            if p == 0 and 0 not in keep:
                p = self.root
            fixed = m.frames[i].parentJoint == m.frames[p].parentJoint
            (self.pairs_fixed if fixed else self.pairs_moving).append((p, i))

    def name(self, i: int) -> str:
        return self.model.frames[i].name

    def transforms(self, q, pairs) -> list[tuple[str, str, list[float]]]:
        """(parent, child, [x, y, z, qx, qy, qz, qw]) at joint positions ``q`` (Pinocchio's
        ``SE3ToXYZQUAT`` of the child's placement in the parent)."""
        pin = self.pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        oMf, out = self.data.oMf, []
        for p, c in pairs:
            out.append((self.name(p), self.name(c), pin.SE3ToXYZQUAT(oMf[p].actInv(oMf[c])).tolist()))
        return out


def quaternion(R) -> list[float]:
    """[x, y, z, w] of one rotation matrix (Pinocchio); the identity for a matrix that is no
    rotation (a record of zeros, before any handle state arrived)."""
    import pinocchio as pin

    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    if not np.isfinite(R).all() or abs(float(R[0] @ R[0]) - 1.0) > 0.1 or abs(float(R[2] @ R[2]) - 1.0) > 0.1:
        return [0.0, 0.0, 0.0, 1.0]
    return pin.Quaternion(R).coeffs().tolist()


def _quaternions(R: np.ndarray) -> np.ndarray:
    """(T, 4) unit quaternions [x, y, z, w] of rotation matrices (T, 3, 3); a matrix that is
    no rotation (a record of zeros, before any handle state arrived) gives the identity."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    out = np.tile([0.0, 0.0, 0.0, 1.0], (len(R), 1))
    ok = np.isfinite(R).all(axis=(1, 2))
    ok[ok] = np.linalg.det(R[ok]) > 0.5
    if ok.any():
        out[ok] = Rotation.from_matrix(R[ok]).as_quat()
    return out


class _Messages:
    """rosbags message builders on one type store."""

    def __init__(self, ts):
        self.ts, T = ts, ts.types
        self.Time, self.Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
        self.Vector3, self.Wrench = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Wrench"]
        self.WrenchStamped, self.JointState = T[TYPES["wrench"]], T[TYPES["joints"]]
        self.Point, self.Quaternion = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
        self.Pose, self.PoseStamped = T["geometry_msgs/msg/Pose"], T[TYPES["pose"]]
        self.Transform, self.TransformStamped = T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/TransformStamped"]
        self.TFMessage, self.String = T[TYPES["tf"]], T[TYPES["string"]]
        self._marker_parts = (T[TYPES["marker"]], T["std_msgs/msg/ColorRGBA"], T["builtin_interfaces/msg/Duration"],
                              T["sensor_msgs/msg/CompressedImage"], T["visualization_msgs/msg/MeshFile"])

    def header(self, t_ns: int, frame: str):
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        return self.Header(stamp=self.Time(sec=sec, nanosec=nsec), frame_id=frame)

    def wrench(self, t_ns, frame, w):
        w = [float(x) for x in w]
        return self.WrenchStamped(header=self.header(t_ns, frame),
                                  wrench=self.Wrench(force=self.Vector3(x=w[0], y=w[1], z=w[2]),
                                                     torque=self.Vector3(x=w[3], y=w[4], z=w[5])))

    def joints(self, t_ns, names, position, velocity):
        return self.JointState(header=self.header(t_ns, ""), name=list(names),
                               position=np.array(position, dtype=np.float64),
                               velocity=np.array(velocity, dtype=np.float64), effort=np.zeros(0))

    def pose(self, t_ns, frame, p, quat):
        return self.PoseStamped(header=self.header(t_ns, frame), pose=self.Pose(
            position=self.Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=self.Quaternion(x=float(quat[0]), y=float(quat[1]), z=float(quat[2]), w=float(quat[3]))))

    def tf(self, t_ns, transforms):
        out = []
        for parent, child, (x, y, z, qx, qy, qz, qw) in transforms:
            out.append(self.TransformStamped(header=self.header(t_ns, parent), child_frame_id=child,
                                             transform=self.Transform(translation=self.Vector3(x=x, y=y, z=z),
                                                                      rotation=self.Quaternion(x=qx, y=qy, z=qz, w=qw))))
        return self.TFMessage(transforms=out)

    def string(self, text: str):
        return self.String(data=text)

    def arrow(self, t_ns, frame, force):
        """A ``Marker`` ARROW from the frame's origin to ``force`` x :data:`ARROW_M_PER_N`."""
        Marker, Color, Duration, Image, Mesh = self._marker_parts
        f = [float(x) * ARROW_M_PER_N for x in force[:3]]
        none = np.zeros(0, dtype=np.uint8)
        return Marker(header=self.header(t_ns, frame), ns="wrench", id=0, type=Marker.ARROW, action=Marker.ADD,
                      pose=self.Pose(position=self.Point(x=0.0, y=0.0, z=0.0),
                                     orientation=self.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                      scale=self.Vector3(x=0.004, y=0.01, z=0.0), color=Color(r=1.0, g=0.3, b=0.1, a=1.0),
                      lifetime=Duration(sec=0, nanosec=0), frame_locked=False,
                      points=[self.Point(x=0.0, y=0.0, z=0.0), self.Point(x=f[0], y=f[1], z=f[2])], colors=[],
                      texture_resource="", texture=Image(header=self.header(0, ""), format="", data=none),
                      uv_coordinates=[], text="", mesh_resource="", mesh_file=Mesh(filename="", data=none),
                      mesh_use_embedded_materials=False)


def _metadata_text(values: dict) -> dict[str, str]:
    """MCAP metadata (text to text): a text value as itself, any other value as JSON."""
    return {str(k): v if isinstance(v, str) else json.dumps(v, default=json_default) for k, v in values.items()}


def write_ros2(reader, path, overwrite: bool = False, every: int = 1) -> dict:
    """Write one session (a :class:`forcelfd.session.SessionReader`) as a ROS 2 MCAP at
    ``path``; every ``every``-th record (1: all).  Returns counts per topic and the time base."""
    from mcap.writer import CompressionType, Writer

    from .robot import load_arm, ur5_urdf_path
    from .session import OutputFile

    ts = _typestore()
    msgs = _Messages(ts)
    arm = load_arm()
    kin = Kinematics(arm)
    joint_names = list(arm.model.names[1:])
    recs = reader.records[::every]
    offset, source = epoch_offset_ns(reader)
    t_epoch = recs["t_ns"].astype(np.int64) + offset
    counts: dict[str, int] = {}

    with OutputFile(path, overwrite=overwrite) as out:
        w = Writer(out.file, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="forcelfd ros2 export")
        schemas, channels = {}, {}

        def channel(topic: str, typename: str) -> int:
            if typename not in schemas:
                text = ts.generate_msgdef(typename, ros_version=2)[0]
                schemas[typename] = w.register_schema(typename, "ros2msg", text.encode())
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "cdr", schemas[typename])
            return channels[topic]

        def put(topic: str, typename: str, t_ns: int, msg) -> None:
            cid = channel(topic, typename)
            data = bytes(ts.serialize_cdr(msg, typename))
            w.add_message(cid, log_time=int(t_ns), publish_time=int(t_ns), data=data, sequence=counts.get(topic, 0))
            counts[topic] = counts.get(topic, 0) + 1

        t0 = int(t_epoch[0]) if len(t_epoch) else offset
        urdf = Path(reader.metadata.get("devices", {}).get("arm", {}).get("urdf") or ur5_urdf_path())
        if urdf.is_file():
            put("/robot_description", TYPES["string"], t0, msgs.string(urdf.read_text()))
        static = kin.transforms(np.zeros(arm.model.nq), kin.pairs_fixed)
        R_world_device = reader.metadata.get("teleop", {}).get("R_world_device")
        if R_world_device is not None:  # the device frame's orientation (its origin is not recorded)
            static.append((WORLD_FRAME, DEVICE_FRAME, [0.0, 0.0, 0.0, *quaternion(R_world_device)]))
        put("/tf_static", TYPES["tf"], t0, msgs.tf(t0, static))
        names = recs.dtype.names
        quats = _quaternions(recs["R_device_handle"].reshape(-1, 3, 3)) if "R_device_handle" in names else None
        for k in range(len(recs)):
            r, t = recs[k], int(t_epoch[k])
            for topic, field in WRENCH_TOPICS.items():
                if field in names:
                    put(topic, TYPES["wrench"], t, msgs.wrench(t, SENSOR_FRAME, r[field]))
            if "wrench_ext" in names:  # the force the teacher feels, as an arrow for the 3D panel
                put("/wrench/external/arrow", TYPES["marker"], t, msgs.arrow(t, SENSOR_FRAME, r["wrench_ext"]))
            put("/joint_states", TYPES["joints"], t, msgs.joints(t, joint_names, r["q"], r["dq"]))
            if "q_cmd" in names and "dq_cmd" in names:
                put("/joint_command", TYPES["joints"], t, msgs.joints(t, joint_names, r["q_cmd"], r["dq_cmd"]))
            if quats is not None:
                put("/handle/pose", TYPES["pose"], t, msgs.pose(t, DEVICE_FRAME, r["p_device_handle"], quats[k]))
            if "force_cmd_device" in names:
                put("/handle/force", TYPES["wrench"], t, msgs.wrench(t, DEVICE_FRAME, r["force_cmd_device"]))
            put("/tf", TYPES["tf"], t, msgs.tf(t, kin.transforms(r["q"], kin.pairs_moving)))
        for e in reader.events:
            t = int(e.t_ns) + offset
            put("/events", TYPES["string"], t, msgs.string(json.dumps({"kind": e.kind, "t_ns": e.t_ns, **e.data},
                                                                       default=json_default)))
        time_base = {"source": source, "offset_ns": offset, "start_epoch_ns": t0, "every": every,
                     "session": str(reader.path)}
        w.add_metadata("forcelfd.time", _metadata_text(time_base))
        for name, values in reader.metadata.items():
            w.add_metadata(name, _metadata_text(values))
        w.finish()
    return {"messages": counts, "time": time_base}


def export_ros2(files, out, overwrite: bool = False, rate_hz: float | None = None) -> dict:
    """Each session of ``files`` as ``out/NAME.mcap`` (:func:`write_ros2`); ``rate_hz``: keep
    every n-th record, n = the recording rate / ``rate_hz`` rounded (None: every record)."""
    from .export import _fps, _names, _read

    _typestore()  # the one-line error before anything is read
    if rate_hz is not None and not (isinstance(rate_hz, (int, float)) and rate_hz > 0):
        raise ConfigError(f"--rate-hz must be a positive number, got {rate_hz!r}")
    summary = {"format": "ros2", "sessions": [], "files": [], "out": str(out), "warnings": []}
    for f, name in zip(files, _names(files)):
        reader = _read(f)
        every = 1 if rate_hz is None else max(1, round(_fps([reader]) / rate_hz))
        summary["warnings"].extend(reader.warnings)
        info = write_ros2(reader, Path(out) / f"{name}.mcap", overwrite=overwrite, every=every)
        summary["sessions"].append({"session": name, "source": str(reader.path), "records": len(reader.records),
                                    **info})
        summary["files"].append(f"{name}.mcap")
    return summary


__all__ = ["TYPES", "WRENCH_TOPICS", "Kinematics", "epoch_offset_ns", "export_ros2", "quaternion", "write_ros2"]
