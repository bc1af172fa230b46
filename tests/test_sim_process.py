"""The wall-clock loop with the simulated devices in their own process (forcelfd_udp buses, or
python-can's udp_multicast; shared-memory arm): a real child process, real drivers, the real loop and session writer."""

from __future__ import annotations

import os

import numpy as np
import pytest

from forcelfd.session import SessionReader
from forcelfd.app.teach import TeachConfig
from forcelfd.app.device_process import ProcessTeachSession
from procs import children, running

MS = 1_000_000
G = 9.81


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = tmp_path_factory.mktemp("proc") / "proc.mcap"
    with ProcessTeachSession(TeachConfig(realtime=True, seed=0), out=path) as s:
        res = s.record(1, max_cycles=1500)
        pid = s.devices.proc.pid
    return res, SessionReader(path), pid


def test_cycles_are_on_the_grid_and_every_record_is_written(run):
    res, r, _ = run
    rec = r.records
    assert res["cycles"] == 1500 == len(rec) and r.summary["dropped"] == 0 and not r.truncated
    np.testing.assert_array_equal(rec["t_ns"] - rec["t_ns"][0], (rec["cycle"] - rec["cycle"][0]) * MS)
    assert rec["skipped"].sum() == res["skipped"] and np.all(rec["lateness_ns"] >= 0)
    assert r.metadata["clock"]["devices"] == "own process"
    assert r.metadata["teleop"]["ik"] == "compiled"  # the wall clock's default when built
    ft_port, haptic_port = (r.metadata["devices"][k]["port"] for k in ("ft", "haptic"))
    assert r.metadata["devices"]["ft"]["bus"] == f"forcelfd_udp:{ft_port[0]}>{ft_port[1]}@1000000"
    assert r.metadata["devices"]["haptic"]["bus"] == f"forcelfd_udp:{haptic_port[0]}>{haptic_port[1]}@1000000"


def test_the_devices_answer_from_the_other_process(run):
    """Timing is the bench's (this may run on a loaded machine at normal priority): here most
    replies arrive, carry the simulated sensor's gauges, and the demonstration started."""
    res, r, pid = run
    rec = r.records
    assert pid != os.getpid()
    assert rec["ft_stale"].mean() < 0.5 and rec["haptic_stale"].mean() < 0.5
    good = rec["ft_stale"] == 0
    np.testing.assert_allclose(rec["wrench_raw"][good], _calibrated(r, rec["gauges"][good]), atol=1e-9)
    (d,) = r.demos
    assert d.labels["initial_position"] == 1 and len(d) > 1000


def _calibrated(r, gauges):
    from forcelfd.ftcal import FTCalibration

    cal = FTCalibration.from_dict(r.metadata["calibration"])
    return cal.gauges_to_wrench(gauges)


def test_the_arm_and_the_payload_come_through_shared_memory(run):
    """Known truths: the servoed arm (in the child) holds the commanded joints, its state
    reaches the loop, and with the payload identified in this process before the child started
    (the same seed: the same container and sensor) the compensated, filtered wrench is the
    ball's weight, as in-process."""
    _, r, _ = run
    rec = r.records
    payload = r.metadata["payload"]
    assert payload["source"] == "identified in simulation before teaching"
    assert abs(payload["identification"]["truth"]["mass_error_pct"]) < 0.1
    assert np.abs(rec["q"][-200:] - rec["q_cmd"][-200:]).max() < 0.01
    f_ext = np.linalg.norm(rec["wrench_ext"][300:, :3], axis=1)
    from forcelfd.tasks.ball_in_box import BallInBoxConfig

    ball_kg = BallInBoxConfig(**r.metadata["task"]["box"]).ball_mass_kg
    assert np.median(f_ext) == pytest.approx(ball_kg * G, rel=0.05)


def test_teleop_cli_records_with_the_devices_in_their_own_process(tmp_path):
    """``forcelfd teleop --realtime`` (the device process is its default with simulated devices):
    one file, every cycle on the grid and written, the metadata saying where the devices ran,
    the demonstrations labelled and stamped."""
    import subprocess
    import sys

    out = tmp_path / "s.mcap"
    run = subprocess.run([sys.executable, "-m", "forcelfd", "teleop", "--realtime", "--demos", "2",
                          "--max-demo-s", "1", "--out", str(out), "--json"], capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr
    import json

    res = json.loads(run.stdout)
    r = SessionReader(out)
    rec = r.records
    assert res["demos"] == 2 and res["records"] == len(rec) == res["cycles"] and res["dropped"] == 0
    assert res["teleop_step"] == "compiled" == r.metadata["teleop"]["ik"] and "Python teleop step" not in run.stderr
    shown = subprocess.run([sys.executable, "-m", "forcelfd", "inspect", str(out)], capture_output=True, text=True,
                           timeout=60)
    assert shown.returncode == 0 and "us, teleop step compiled" in shown.stdout  # on the force path line
    assert r.metadata["clock"]["devices"] == "own process" and r.metadata["clock"]["pipelined_io"] is True
    np.testing.assert_array_equal(rec["t_ns"] - rec["t_ns"][0], (rec["cycle"] - rec["cycle"][0]) * MS)
    assert [d.labels["initial_position"] for d in r.demos] == [1, 2]  # the schedule: one per position
    assert [d.labels["success"] for d in r.demos] == [False, False]  # 1 s is too short to succeed
    # each start event carries the deadline of its first record's cycle (periods may be skipped)
    assert [d.start_ns for d in r.demos] == [int(d.records["t_ns"][0]) for d in r.demos]


def test_python_cans_udp_multicast_link_carries_the_same_devices(tmp_path):
    """The bench's alternative link: the same frames over python-can's udp_multicast."""
    path = tmp_path / "mc.mcap"
    with ProcessTeachSession(TeachConfig(realtime=True, seed=0), out=path, link="udp_multicast", true_payload=True) as s:
        res = s.record(1, max_cycles=600)
    r = SessionReader(path)
    rec = r.records
    assert res["cycles"] == 600 == len(rec) and r.summary["dropped"] == 0
    assert r.metadata["devices"]["ft"]["bus"] == "udp_multicast:ff11::7079@1000000"
    assert r.metadata["payload"]["source"] == "simulation model (not identified)"
    assert rec["ft_stale"].mean() < 0.5 and rec["haptic_stale"].mean() < 0.5
    good = rec["ft_stale"] == 0
    np.testing.assert_allclose(rec["wrench_raw"][good], _calibrated(r, rec["gauges"][good]), atol=1e-9)


def test_an_unknown_link_is_refused_before_any_process_starts():
    from forcelfd.errors import ConfigError

    with pytest.raises(ConfigError, match="link must be one of forcelfd_udp, udp_multicast"):
        ProcessTeachSession(TeachConfig(realtime=True, seed=0), link="tcp", true_payload=True)


def test_a_payload_file_is_used_as_given_and_another_tasks_is_refused(tmp_path):
    """The lab's order: identify, then teach with the file.  The session compensates with the
    file's payload (the bias converted to this driver's tare) and says where it came from."""
    from forcelfd.calibrate import IdentifiedPayload
    from forcelfd.errors import ConfigError
    from forcelfd.app.teach import TeachSession

    box, bottle = tmp_path / "box.json", tmp_path / "bottle.json"
    for task, f in (("ball-in-box", box), ("pouring", bottle)):
        with TeachSession(TeachConfig(task=task, seed=0), out=None) as s:
            s.identified.save(f)
    given = IdentifiedPayload.load(box)
    path = tmp_path / "given.mcap"
    with ProcessTeachSession(TeachConfig(realtime=True, seed=0, payload=str(box)), out=path) as s:
        s.record(1, max_cycles=300)
        np.testing.assert_array_equal(s.payload.pi, given.params.pi)  # as identified, not the model's
        np.testing.assert_allclose(s.payload.bias, given.params_for(s.ft.calibration, s.ft.bias).bias, atol=0)
    assert SessionReader(path).metadata["payload"]["source"] == f"payload file {box}"
    with pytest.raises(ConfigError, match="pouring"):
        ProcessTeachSession(TeachConfig(realtime=True, seed=0, payload=str(bottle)))


def test_teleop_cli_in_process_keeps_the_nodes_in_the_loops_process(tmp_path):
    """``--realtime --in-process``: the threaded in-process wiring, the same file format."""
    import subprocess
    import sys

    out = tmp_path / "in.mcap"
    run = subprocess.run([sys.executable, "-m", "forcelfd", "teleop", "--realtime", "--in-process", "--demos", "1",
                          "--max-demo-s", "0.5", "--ik", "python", "--out", str(out), "--json"],
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr
    assert "note: the Python teleop step runs on the wall clock (--ik python)" in run.stderr
    r = SessionReader(out)
    assert r.metadata["teleop"]["ik"] == "python"
    assert "devices" not in r.metadata["clock"] and r.metadata["clock"]["kind"] == "wall"
    assert r.metadata["devices"]["ft"]["bus"].startswith("virtual:") and len(r.demos) == 1
    assert r.summary["records"] == len(r.records) and r.summary["dropped"] == 0


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (Linux)")
def test_a_session_file_that_cannot_be_written_still_stops_the_device_process():
    """A full disk: the recording stops at the first failed write with the writer's
    SessionError, close() raises it again, and only after the device process has stopped and
    its shared memory and buses are released."""
    from forcelfd.errors import SessionError

    with open("/dev/full", "wb", buffering=0) as full:  # unbuffered: closing it has nothing to write
        s = ProcessTeachSession(TeachConfig(realtime=True, seed=0), out=full, true_payload=True)
        with pytest.raises(SessionError, match="No space left on device"):
            s.record(1, max_cycles=3000)
        with pytest.raises(SessionError, match="No space left on device"):
            s.close()
    assert not s.devices.proc.is_alive() and s.devices.proc.exitcode == 0 and s._closers == []


def test_the_device_process_schedules_random_starts_last():
    """TeachConfig.random_demos reaches the child's task runner (the same make_runner as in process)."""
    with ProcessTeachSession(TeachConfig(realtime=True, seed=0, random_demos=2), true_payload=True) as s:
        starts = [d["initial_position"] for d in s.devices.schedule(4)]
    from forcelfd.task import training_schedule

    assert starts == training_schedule(4, list(range(1, 11)), 2) and starts[2:] == ["random", "random"]


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc (Linux)")
def test_sigkill_of_teleop_realtime_keeps_completed_demos_and_stops_the_device_process(tmp_path):
    """The wall clock's default wiring writes in the loop's slack (no writer thread): killed
    with SIGKILL in its third demonstration, the file still holds the two completed ones and
    all but the last moments of the third, and the orphaned device process exits (its pipe to
    the loop closes).  The loss is read as the kill's wall time less the last record's, which
    also counts any time the loop was not run just before the kill: beside 4 CPU burners or 3
    disk writers it was 0.001-0.034 s in 8 runs, but one CI run beside a test suite, a C++ build
    and a demo on the 2 cores read 1.005 s (2026-12-25), so the bound is 2 s."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "forcelfd", "teleop", "--realtime", "--demos", "3", "--max-demo-s",
                             "4", "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stderr:
            if line.startswith("demo 2/3"):
                break
        # into the third demonstration by more than the second the kill may lose: the reset between
        # demonstrations takes 0.4 s at load 6 and more on a busier machine (at 1.2 s the kill fell
        # within the third's first second at load 8-10, which may legitimately leave nothing of it)
        time.sleep(2.5)
        kids = children(proc.pid)
        kill_ns = time.monotonic_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGKILL and kids
    with pytest.warns(Warning):
        r = SessionReader(out)
    assert r.truncated
    d0, d1, d2 = r.demos
    assert d0.complete and d1.complete and not d2.complete and len(d2) > 0
    assert int(r.records["t_ns"][-1]) >= kill_ns - 2_000_000_000  # at most the last 2 s lost, stalls included
    deadline = time.monotonic() + 15
    while any(os.path.exists(f"/proc/{c}") for c in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(running(c) for c in kids), "the device process outlived the killed loop"
