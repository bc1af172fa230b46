"""The files read by Foxglove's own libraries (optional: needs node and the npm packages).

Foxglove's app parses MCAP with ``@mcap/core``, ROS 2 schemas with ``@foxglove/rosmsg`` and CDR
with ``@foxglove/rosmsg2-serialization`` (ROS 1 with ``@foxglove/rosmsg-serialization``);
``tests/foxglove/read_mcap.cjs`` reads a file with them and prints what they decode.  To run:

    npm install --prefix ~/.cache/forcelfd-node @mcap/core @mcap/support @foxglove/rosmsg \\
        @foxglove/rosmsg-serialization @foxglove/rosmsg2-serialization
    FORCELFD_NODE_MODULES=~/.cache/forcelfd-node/node_modules python -m pytest tests/test_foxglove_readers.py

Checked: an exported ROS 2 file (profile, channels, schemas, every WrenchStamped / JointState /
PoseStamped value, the transforms as rosbags decodes them, the URDF, the events) and a native
session (its /cycle records field by field, its events).  Not checked: Foxglove's panels
themselves (no display here)."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from forcelfd.cli import main
from forcelfd.session import SessionReader

NODE_MODULES = os.environ.get("FORCELFD_NODE_MODULES", "")
PACKAGES = ("@mcap/core", "@mcap/support", "@foxglove/rosmsg", "@foxglove/rosmsg-serialization",
            "@foxglove/rosmsg2-serialization")
SCRIPT = Path(__file__).parent / "foxglove" / "read_mcap.cjs"

pytestmark = pytest.mark.skipif(
    shutil.which("node") is None or not NODE_MODULES
    or not all((Path(NODE_MODULES) / p / "package.json").exists() for p in PACKAGES),
    reason="needs node and FORCELFD_NODE_MODULES=DIR/node_modules with " + ", ".join(PACKAGES))


def foxglove_read(path: Path) -> dict:
    res = subprocess.run(["node", str(SCRIPT), str(path)], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "NODE_PATH": NODE_MODULES})
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("foxglove")
    session = d / "s.mcap"
    assert main(["teleop", "--sim", "--demos", "1", "--max-demo-s", "0.3", "--out", str(session)]) == 0
    assert main(["export", str(session), "--format", "ros2", "--out", str(d / "ros2")]) == 0
    return session, d / "ros2" / "s.mcap"


def _wrench(m):
    f, t = m["wrench"]["force"], m["wrench"]["torque"]
    return [f["x"], f["y"], f["z"], t["x"], t["y"], t["z"]]


def test_foxglove_reads_the_ros2_export(files):
    session, ros2 = files
    reader = SessionReader(session)
    rec = reader.records
    got = foxglove_read(ros2)
    assert got["profile"] == "ros2"
    ch = got["channels"]
    types = {"/wrench/raw": "geometry_msgs/msg/WrenchStamped", "/wrench/filtered": "geometry_msgs/msg/WrenchStamped",
             "/wrench/external": "geometry_msgs/msg/WrenchStamped", "/handle/force": "geometry_msgs/msg/WrenchStamped",
             "/wrench/external/arrow": "visualization_msgs/msg/Marker", "/joint_states": "sensor_msgs/msg/JointState",
             "/joint_command": "sensor_msgs/msg/JointState", "/handle/pose": "geometry_msgs/msg/PoseStamped",
             "/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage",
             "/robot_description": "std_msgs/msg/String", "/events": "std_msgs/msg/String"}
    assert {t: c["schemaName"] for t, c in ch.items()} == types
    assert {(c["schemaEncoding"], c["messageEncoding"]) for c in ch.values()} == {("ros2msg", "cdr")}
    per_record = set(types) - {"/tf_static", "/robot_description", "/events"}
    assert all(ch[t]["count"] == len(rec) for t in per_record)
    assert ch["/tf_static"]["count"] == ch["/robot_description"]["count"] == 1
    msgs = {t: [m["message"] for m in v] for t, v in got["messages"].items()}
    stamps = np.array([m["header"]["stamp"]["sec"] * 10**9 + m["header"]["stamp"]["nanosec"]
                       for m in msgs["/wrench/raw"]])
    assert np.all(np.diff(stamps) > 0) and stamps[0] > 1_600_000_000 * 10**9  # epoch times, not 1970
    assert [int(m["logTime"]) for m in got["messages"]["/wrench/raw"]] == stamps.tolist()
    for topic, field in (("/wrench/raw", "wrench_raw"), ("/wrench/filtered", "wrench_filtered"),
                         ("/wrench/external", "wrench_ext"), ("/handle/force", "force_cmd_device")):
        np.testing.assert_array_equal([_wrench(m) for m in msgs[topic]], rec[field])  # exactly
    js = msgs["/joint_states"]
    np.testing.assert_array_equal([m["position"] for m in js], rec["q"])
    np.testing.assert_array_equal([m["velocity"] for m in js], rec["dq"])
    assert js[0]["name"][0] == "shoulder_pan_joint" and len(js[0]["name"]) == 6
    pos = [[m["pose"]["position"][k] for k in "xyz"] for m in msgs["/handle/pose"]]
    np.testing.assert_array_equal(pos, rec["p_device_handle"])
    assert msgs["/robot_description"][0]["data"].lstrip().startswith("<?xml")
    assert [json.loads(m["data"])["kind"] for m in msgs["/events"]] == [e.kind for e in reader.events]
    # the transforms equal what rosbags (an independent reader, tests/test_ros2_export.py) decodes
    rosbags = pytest.importorskip("rosbags.highlevel")
    with rosbags.AnyReader([ros2]) as r:
        ref = {}
        for c, _, raw in r.messages():
            if c.topic in ("/tf", "/tf_static"):
                ref.setdefault(c.topic, []).append(r.deserialize(raw, c.msgtype))
    for topic in ("/tf", "/tf_static"):
        assert len(msgs[topic]) == len(ref[topic])
        for mine, theirs in zip(msgs[topic], ref[topic]):
            assert [t["child_frame_id"] for t in mine["transforms"]] == [t.child_frame_id for t in theirs.transforms]
            a = [[t["transform"]["translation"][k] for k in "xyz"] + [t["transform"]["rotation"][k] for k in "xyzw"]
                 for t in mine["transforms"]]
            b = [[t.transform.translation.x, t.transform.translation.y, t.transform.translation.z,
                  t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w]
                 for t in theirs.transforms]
            assert a == b


def test_foxglove_reads_the_native_session(files):
    session, _ = files
    reader = SessionReader(session)
    rec = reader.records
    got = foxglove_read(session)
    ch = got["channels"]
    assert ch["/cycle"] == {"schemaName": "forcelfd/Cycle", "schemaEncoding": "ros1msg", "messageEncoding": "ros1",
                            "count": len(rec)}
    assert (ch["/events"]["schemaEncoding"], ch["/events"]["messageEncoding"]) == ("jsonschema", "json")
    cycles = [m["message"] for m in got["messages"]["/cycle"]]
    for name in rec.dtype.names:  # every field of every record, as Foxglove's ROS 1 reader decodes it
        mine = np.array([c[name] for c in cycles])
        if rec[name].dtype.kind in "iu":
            mine = mine.astype(np.int64)  # 64-bit integers come as decimal strings
        np.testing.assert_array_equal(mine.reshape(rec[name].shape), rec[name], err_msg=name)
    events = [m["message"] for m in got["messages"]["/events"]]
    assert [(e["kind"], e["t_ns"]) for e in events] == [(e.kind, e.t_ns) for e in reader.events]
