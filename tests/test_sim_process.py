"""The wall-clock loop with the simulated devices in their own process (udp_multicast buses,
shared-memory arm): a real child process, real drivers, the real loop and session writer."""

from __future__ import annotations

import os

import numpy as np
import pytest

from forcelfd.session import SessionReader
from forcelfd.sim import TeachConfig
from forcelfd.sim_process import ProcessTeachSession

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
    assert r.metadata["devices"]["ft"]["bus"].startswith("udp_multicast")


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
    reaches the loop, and with the child's payload
    model the compensated, filtered wrench is the ball's weight, as in-process."""
    _, r, _ = run
    rec = r.records
    assert np.abs(rec["q"][-200:] - rec["q_cmd"][-200:]).max() < 0.01
    f_ext = np.linalg.norm(rec["wrench_ext"][300:, :3], axis=1)
    from forcelfd.tasks.ball_in_box import BallInBoxConfig

    ball_kg = BallInBoxConfig(**r.metadata["task"]["box"]).ball_mass_kg
    assert np.median(f_ext) == pytest.approx(ball_kg * G, rel=0.05)


def test_teleop_cli_records_with_the_devices_in_their_own_process(tmp_path):
    """``forcelfd teleop --realtime --device-process``: one file, every cycle on the grid and
    written, the metadata saying where the devices ran, the demonstrations labelled and stamped."""
    import subprocess
    import sys

    out = tmp_path / "s.mcap"
    run = subprocess.run([sys.executable, "-m", "forcelfd", "teleop", "--realtime", "--device-process", "--demos", "2",
                          "--max-demo-s", "1", "--out", str(out), "--json"], capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr
    import json

    res = json.loads(run.stdout)
    r = SessionReader(out)
    rec = r.records
    assert res["demos"] == 2 and res["records"] == len(rec) == res["cycles"] and res["dropped"] == 0
    assert r.metadata["clock"]["devices"] == "own process" and r.metadata["clock"]["pipelined_io"] is True
    np.testing.assert_array_equal(rec["t_ns"] - rec["t_ns"][0], (rec["cycle"] - rec["cycle"][0]) * MS)
    assert [d.labels["initial_position"] for d in r.demos] == [1, 2]  # the schedule: one per position
    assert [d.labels["success"] for d in r.demos] == [False, False]  # 1 s is too short to succeed
    # each start event carries the deadline of its first record's cycle (periods may be skipped)
    assert [d.start_ns for d in r.demos] == [int(d.records["t_ns"][0]) for d in r.demos]
