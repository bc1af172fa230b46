"""forcelfd export --format ros2: rosbags (an independent ROS 2 reader) opens the file and
every message holds the recorded values; the transforms compose to Pinocchio's forward
kinematics; stamps are epoch times from the recorded wall-clock reference."""

import json

import numpy as np
import pytest

pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader  # noqa: E402

from forcelfd.cli import main  # noqa: E402
from forcelfd.robot import load_arm  # noqa: E402
from forcelfd.ros2 import epoch_offset_ns, export_ros2  # noqa: E402
from forcelfd.session import SessionReader, SessionWriter, new_record  # noqa: E402


@pytest.fixture(scope="module")
def teleop_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("ros2") / "s.mcap"
    assert main(["teleop", "--sim", "--demos", "1", "--max-demo-s", "0.4", "--out", str(out)]) == 0
    return out


def _messages(path):
    """{topic: [(log_time, message)]} read by rosbags from the file's own definitions."""
    out = {}
    with AnyReader([path]) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype)))
        types = {c.topic: c.msgtype for c in r.connections}
    return out, types


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _matrix(qx, qy, qz, qw):
    return np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                     [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                     [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]])


def _se3(tf):
    T = np.eye(4)
    q = tf.transform.rotation
    T[:3, :3] = _matrix(q.x, q.y, q.z, q.w)
    p = tf.transform.translation
    T[:3, 3] = p.x, p.y, p.z
    return T


def test_rosbags_reads_every_record_with_its_values(tmp_path, teleop_session):
    summary = export_ros2([teleop_session], tmp_path / "out")
    path = tmp_path / "out" / "s.mcap"
    reader = SessionReader(teleop_session)
    rec = reader.records
    msgs, types = _messages(path)
    assert types["/wrench/external"] == "geometry_msgs/msg/WrenchStamped"
    assert types["/joint_states"] == "sensor_msgs/msg/JointState" and types["/tf"] == "tf2_msgs/msg/TFMessage"
    offset, source = epoch_offset_ns(reader)
    assert source == "file modification time" and summary["sessions"][0]["time"]["offset_ns"] == offset
    t_epoch = rec["t_ns"] + offset
    assert t_epoch[0] > 1_600_000_000 * 10**9  # a date, not 1970
    for topic, field in (("/wrench/raw", "wrench_raw"), ("/wrench/filtered", "wrench_filtered"),
                         ("/wrench/external", "wrench_ext"), ("/handle/force", "force_cmd_device")):
        got = msgs[topic]
        assert len(got) == len(rec)
        w = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z,
                       m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z] for _, m in got])
        np.testing.assert_array_equal(w, rec[field])
        np.testing.assert_array_equal([t for t, _ in got], t_epoch)
        np.testing.assert_array_equal([_stamp(m) for _, m in got], t_epoch)
        assert {m.header.frame_id for _, m in got} == {"haptic_device" if field == "force_cmd_device" else "wrist_sensor"}
    js = msgs["/joint_states"]
    np.testing.assert_array_equal([m.position for _, m in js], rec["q"])
    np.testing.assert_array_equal([m.velocity for _, m in js], rec["dq"])
    assert list(js[0][1].name) == list(load_arm().model.names[1:])
    cmd = msgs["/joint_command"]
    np.testing.assert_array_equal([m.position for _, m in cmd], rec["q_cmd"])
    poses = msgs["/handle/pose"]
    np.testing.assert_array_equal([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in poses],
                                  rec["p_device_handle"])
    R = np.array([_matrix(m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w)
                  for _, m in poses])
    np.testing.assert_allclose(R, rec["R_device_handle"].reshape(-1, 3, 3), atol=1e-12)
    arrows = msgs["/wrench/external/arrow"]
    assert types["/wrench/external/arrow"] == "visualization_msgs/msg/Marker" and len(arrows) == len(rec)
    tips = np.array([[m.points[1].x, m.points[1].y, m.points[1].z] for _, m in arrows])
    np.testing.assert_allclose(tips, rec["wrench_ext"][:, :3] * 0.02, rtol=1e-15, atol=0)
    assert {m.type for _, m in arrows} == {0} and {m.header.frame_id for _, m in arrows} == {"wrist_sensor"}
    events = [json.loads(m.data) for _, m in msgs["/events"]]
    assert [e["kind"] for e in events] == [e.kind for e in reader.events]
    assert "<robot" in msgs["/robot_description"][0][1].data


def test_transforms_compose_to_the_forward_kinematics(tmp_path, teleop_session):
    import pinocchio as pin

    export_ros2([teleop_session], tmp_path / "out", rate_hz=50)
    msgs, _ = _messages(tmp_path / "out" / "s.mcap")
    rec = SessionReader(teleop_session).records[::20]
    static = {tf.child_frame_id: (tf.header.frame_id, _se3(tf)) for tf in msgs["/tf_static"][0][1].transforms}
    arm = load_arm()
    data = arm.model.createData()
    assert len(msgs["/tf"]) == len(rec)
    for (t, m), r in zip(msgs["/tf"], rec):
        tree = dict(static) | {tf.child_frame_id: (tf.header.frame_id, _se3(tf)) for tf in m.transforms}
        frame, T = "wrist_sensor", np.eye(4)
        while frame in tree:  # walk up to the root
            parent, T_pc = tree[frame]
            T, frame = T_pc @ T, parent
        assert frame == "world"
        pin.framesForwardKinematics(arm.model, data, r["q"])
        np.testing.assert_allclose(T, data.oMf[arm.sensor_frame_id].homogeneous, atol=1e-12)


def test_recorded_wall_reference_gives_the_stamps(tmp_path):
    epoch, mono = 1_790_000_000_123_456_789, 5_000_000_000
    recs = new_record(30)
    recs["t_ns"] = mono + 2_000_000 + np.arange(30) * 1_000_000
    recs["R_device_handle"] = np.eye(3).ravel()
    path = tmp_path / "wall.mcap"
    with SessionWriter(path, {"clock": {"kind": "wall", "period_ns": 1_000_000, "epoch_ns": epoch,
                                        "monotonic_ns": mono}}, block=True) as w:
        for r in recs:
            w.put(r)
    export_ros2([path], tmp_path / "out")
    msgs, _ = _messages(tmp_path / "out" / "wall.mcap")
    np.testing.assert_array_equal([_stamp(m) for _, m in msgs["/joint_states"]], recs["t_ns"] - mono + epoch)


def test_an_independent_cdr_decoder_reads_the_same(tmp_path, teleop_session):
    mcap_ros2 = pytest.importorskip("mcap_ros2.decoder")
    from mcap.reader import make_reader

    export_ros2([teleop_session], tmp_path / "out", rate_hz=100)
    rec = SessionReader(teleop_session).records[::10]
    with open(tmp_path / "out" / "s.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[mcap_ros2.DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        got = [m.wrench.force.x for _, _, _, m in reader.iter_decoded_messages(topics=["/wrench/external"])]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    np.testing.assert_array_equal(got, rec["wrench_ext"][:, 0])
    assert meta["task"]["name"] == "ball-in-box"  # text as itself, not quoted JSON
    assert json.loads(meta["task"]["max_demo_s"]) == 0.4 and meta["forcelfd.time"]["source"] == "file modification time"


def test_cli_writes_one_file_per_session_and_refuses_to_overwrite(tmp_path, teleop_session, capsys):
    out = tmp_path / "out"
    args = ["export", str(teleop_session), "--format", "ros2", "--out", str(out), "--rate-hz", "100", "--json"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["files"] == ["s.mcap"] and summary["sessions"][0]["time"]["every"] == 10
    before = (out / "s.mcap").read_bytes()
    assert main(args) != 0 and "--overwrite" in capsys.readouterr().err
    assert (out / "s.mcap").read_bytes() == before
