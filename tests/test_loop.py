"""The loop end to end on the simulated default: real CAN nodes and drivers on python-can
virtual buses, MuJoCo ball-in-box, scripted teacher, session file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from forcelfd.calibrate import IdentifyConfig
from forcelfd.errors import ConfigError
from forcelfd.safety import Flag, State
from forcelfd.session import SessionReader, part_path
from forcelfd.app.teach import TeachConfig, TeachSession

MS = 1_000_000
G = 9.81


def record(path, cycles, seed=0, hook=None, **cfg):
    with TeachSession(TeachConfig(seed=seed, **cfg), out=path) as s:
        if hook is not None:
            inner = s.loop.on_cycle

            def on_cycle(loop, rec):
                hook(s, loop)
                inner(loop, rec)

            s.loop.on_cycle = on_cycle
        res = s.record(1, max_cycles=cycles)
        ball_kg = s.runner.task.config.ball_mass_kg
        calibration = s.ft.calibration
    return res, SessionReader(path), ball_kg, calibration


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    path = tmp_path_factory.mktemp("loop") / "demo.mcap"
    return record(path, 900)


def test_a_demonstration_is_recorded_through_the_devices(demo):
    res, r, _, cal = demo
    assert res["cycles"] == 900 and res["overruns"] == 0 and res["faults"] == 0
    assert not r.truncated and len(r.records) == 900 and r.summary["dropped"] == 0
    rec = r.records
    np.testing.assert_array_equal(rec["t_ns"], np.arange(900) * MS)  # the simulated clock's grid
    np.testing.assert_array_equal(rec["cycle"], np.arange(900))
    assert rec["ft_stale"].sum() == 0 and rec["haptic_stale"].sum() == 0
    # the F/T wrench is the driver's calibration of the gauges that crossed the bus
    np.testing.assert_allclose(rec["wrench_raw"], cal.gauges_to_wrench(rec["gauges"]), atol=1e-9)
    (d,) = r.demos
    assert d.labels["task"] == "ball-in-box" and d.labels["initial_position"] == 1 and len(d) == 900
    assert d.start_ns == rec["t_ns"][0] == 0  # the start event carries its first record's time
    assert r.metadata["task"]["action"] == "dq_cmd" and len(r.metadata["filter"]["taps"]) == 76
    assert r.metadata["calibration"]["serial"] == r.metadata["devices"]["ft"]["serial"]


def test_the_teacher_feels_the_ball_weight(demo):
    """Known truth: compensated and filtered, the wrist wrench is the ball's weight (on
    average over the demonstration: the ball rolls and the mount vibrates), and the device
    renders it downwards in the device frame once the engage ramp is done."""
    _, r, ball_kg, _ = demo
    rec = r.records
    weight = ball_kg * G
    f_ext = np.linalg.norm(rec["wrench_ext"][100:, :3], axis=1)
    assert f_ext.mean() == pytest.approx(weight, rel=0.03)
    # the payload model removed the container: the raw wrench is several times larger
    assert np.linalg.norm(rec["wrench_raw"][100:, :3], axis=1).mean() > 3 * weight
    # the handle's z is world up (R_world_device = I): the weight is rendered as -z
    f = rec["force_cmd_device"]
    engaged = np.nonzero(rec["buttons"] & 1)[0][0]
    assert 0 < engaged < 100 and np.all(f[:engaged] == 0.0)  # nothing before the clutch
    after_ramp = f[engaged + 520 :]
    assert after_ramp[:, 2].mean() == pytest.approx(-weight, rel=0.05)
    assert np.linalg.norm(after_ramp[:, :2].mean(axis=0)) < 0.1 * weight
    assert np.all(np.linalg.norm(f[:, 3:], axis=1) <= 0.15 + 1e-9)  # the torque clamp
    # the ramp: half-way through it, about half the force
    assert f[engaged + 250, 2] / after_ramp[:, 2].mean() == pytest.approx(0.5, abs=0.1)
    # the action: dq_cmd is the difference of successive commands
    np.testing.assert_allclose(rec["dq_cmd"][engaged + 1 :], np.diff(rec["q_cmd"][engaged:], axis=0) / 1e-3,
                               atol=1e-9)


def test_the_same_seed_gives_the_same_session(tmp_path):
    a = record(tmp_path / "a.mcap", 300, seed=3)[1]
    b = record(tmp_path / "b.mcap", 300, seed=3)[1]
    c = record(tmp_path / "c.mcap", 300, seed=4)[1]
    assert a.records.tobytes() == b.records.tobytes()
    assert [(e.kind, e.t_ns, e.data) for e in a.events] == [(e.kind, e.t_ns, e.data) for e in b.events]
    assert a.records.tobytes() != c.records.tobytes()


def test_the_compiled_teleop_step_drives_the_same_session_to_rounding(tmp_path, demo):
    """The simulated clock's default is the Python step (its sessions stay as recorded); the same
    seed with ``ik="compiled"`` goes through forcelfd._ikstep in the loop and records the same
    session to rounding: the arm's commands within 1e-9 rad over 900 cycles of teaching."""
    _, py, _, _ = demo
    _, cc, _, _ = record(tmp_path / "compiled.mcap", 900, ik="compiled")
    assert py.metadata["teleop"]["ik"] == "python" and cc.metadata["teleop"]["ik"] == "compiled"
    a, b = py.records, cc.records
    moved = np.max(np.abs(a["q_cmd"] - a["q_cmd"][0]))
    assert moved > 0.01  # the teacher moved the arm: the step ran engaged
    assert np.max(np.abs(a["q_cmd"] - b["q_cmd"])) < 1e-9
    assert np.max(np.abs(a["dq_cmd"] - b["dq_cmd"])) < 1e-6
    np.testing.assert_array_equal(a["supervisor_state"], b["supervisor_state"])
    with pytest.raises(ConfigError, match="unknown teleop step 'fast'; choose one of auto, python, compiled"):
        TeachConfig(ik="fast")


@pytest.mark.parametrize("pipelined", [False, True])
def test_a_stale_ft_reply_zeroes_the_force_in_that_cycle_and_the_arm_holds(tmp_path, pipelined):
    """Pipelined, cycle k's request goes out at the end of cycle k - 1 (before its on_cycle), so
    the fault is set up one cycle earlier; what the loop does with the stale sample is the same."""
    k = 700  # well after the engage ramp started: the force is not zero

    def hook(s, loop):
        if loop.tick.cycle == k - 1 - pipelined:
            s.ft_faults.inject("drop", 1)  # the node will not answer cycle k's request

    _, r, _, _ = record(tmp_path / "stale.mcap", k + 120, hook=hook, pipelined=pipelined)
    rec = r.records
    assert r.metadata["clock"]["pipelined_io"] is pipelined
    assert np.linalg.norm(rec["force_cmd_device"][k - 1]) > 0.1
    assert rec["ft_stale"][k] == 1 and rec["ft_stale"].sum() == 1
    assert np.all(rec["force_cmd_device"][k] == 0.0)
    assert rec["supervisor_state"][k] == State.FAULT
    np.testing.assert_array_equal(rec["q_cmd"][k], rec["q_cmd"][k - 1])  # holds the last good target
    assert np.all(rec["dq_cmd"][k] == 0.0)
    # resumes after resume_good_cycles (10) good cycles, the force ramping in again
    resume = k + 10
    assert np.all(rec["supervisor_state"][k:resume] == State.FAULT)
    assert rec["supervisor_state"][resume] == State.OK
    np.testing.assert_array_equal(rec["q_cmd"][k:resume], np.repeat(rec["q_cmd"][k - 1 : k], 10, axis=0))
    before = np.linalg.norm(rec["force_cmd_device"][k - 1, :3])
    assert np.linalg.norm(rec["force_cmd_device"][resume, :3]) < 0.01 * before
    # 100 cycles into the 500-cycle ramp: about a fifth of the force
    assert np.linalg.norm(rec["force_cmd_device"][resume + 100, :3]) / before == pytest.approx(0.2, abs=0.08)
    assert [e.data["reasons"] for e in r.supervisor_events] == [["ft_stale"], []]


def test_a_command_fault_holds_the_arm_in_that_cycle_and_zeroes_the_force_from_the_next(demo, tmp_path):
    """The force is sent before the teleop step (the haptic channel first), so a fault found
    in the step's command holds the arm in that same cycle and zeroes the force from the next
    one.  A supervisor velocity bound below the teacher's fastest command makes the command
    check trip while the measured joints (which lag the command) are still inside it."""
    from forcelfd.robot import load_arm
    from forcelfd.safety import Flag, SafetyConfig

    dq_max = load_arm().dq_max
    fastest = np.max(np.abs(demo[1].records["dq_cmd"]) / dq_max)
    factor = 0.9 * fastest
    _, r, _, _ = record(tmp_path / "cmd.mcap", 900, safety=SafetyConfig(velocity_limit_factor=factor))
    rec = r.records
    limit = factor * dq_max
    k = int(np.nonzero(rec["supervisor_flags"])[0][0])
    assert rec["supervisor_flags"][k] == Flag.VELOCITY_LIMIT and rec["supervisor_state"][k] == State.FAULT
    assert np.all(np.abs(rec["dq"][k]) <= limit)  # the inputs were good: the command tripped it
    assert np.linalg.norm(rec["force_cmd_device"][k]) > 0.1  # sent before the step found the fault
    assert np.all(rec["force_cmd_device"][k + 1] == 0.0)  # zero from the next cycle on
    np.testing.assert_array_equal(rec["q_cmd"][k], rec["q_cmd"][k - 1])  # the arm holds in that cycle
    assert np.all(rec["dq_cmd"][k] == 0.0)
    assert np.all(np.abs(rec["dq_cmd"]) <= limit)  # no command past the bound reached the arm
    assert r.supervisor_events[0].data["reasons"] == ["velocity_limit"]


def test_the_force_goes_out_before_the_arm_command_and_its_path_is_timed(tmp_path):
    """On the wall clock: each cycle sends the force, then runs the teleop step and commands
    the arm; ``t_force_ns`` (end of the read to the force sent) is part of compute + write.
    What holds on a busy machine as well (replies then miss their deadline): the identification
    before it waits for enough valid samples, and every stale F/T sample is flagged and counted,
    with no force rendered from it."""
    order = []

    def hook(s, loop):
        if not order:
            send, command = s.loop.haptic.send_force, s.loop.arm.command
            s.loop.haptic.send_force = lambda f: (order.append("force"), send(f))[1]
            s.loop.arm.command = lambda q: (order.append("arm"), command(q))[1]

    _, r, _, _ = record(tmp_path / "order.mcap", 200, hook=hook, realtime=True)
    rec = r.records
    # cycles 1-199 (the hook wraps after cycle 0), then the loop's safe outputs on the way out
    assert order[:400] == ["force", "arm"] * 199 + ["force", "arm"]
    force, compute, write = rec["t_force_ns"][1:], rec["t_compute_ns"][1:], rec["t_write_ns"][1:]
    assert np.all(force > 0) and np.all(force < compute + write)
    stale = rec["ft_stale"].astype(bool)
    assert np.all(rec["supervisor_flags"][stale] & Flag.FT_STALE) and np.all(rec["force_cmd_device"][stale] == 0.0)
    held = r.metadata["payload"]["identification"]["windows_held"]
    assert 1 <= min(held) and max(held) <= IdentifyConfig().max_windows


def test_pipelined_bus_io_uses_what_the_devices_sampled_at_the_end_of_the_cycle_before(tmp_path):
    """Pipelined bus I/O under the simulated clock (nodes serviced in the loop's thread): the
    SYNC of cycle k goes out at the end of cycle k - 1, before the world and the teacher step,
    so the handle pose recorded in cycle k is the teacher's pose after step k - 1; round trip,
    it is the pose after step k.  Either way the same seed gives the same file."""
    seen = {}

    def hook(s, loop):  # after cycle k's work, before the step into cycle k + 1
        p, _, buttons = s._handle.value
        seen.setdefault(s.config.pipelined, []).append((loop.tick.cycle, np.array(p), buttons))

    rt = record(tmp_path / "rt.mcap", 400, hook=hook, pipelined=False)[1].records
    pl = record(tmp_path / "pl.mcap", 400, hook=hook, pipelined=True)[1].records
    again = record(tmp_path / "pl2.mcap", 400, hook=hook, pipelined=True)[1].records
    assert pl.tobytes() == again.tobytes() and pl.tobytes() != rt.tobytes()
    assert pl["haptic_stale"].sum() == 0 and pl["ft_stale"].sum() == 0
    quantum = 0.5e-5 + 1e-12  # TPDO1: 10 um per count
    for recs, lag, key in ((rt, 0, False), (pl, 1, True)):
        for cycle, p, buttons in seen[key][: 399 - lag]:
            k = cycle + lag
            assert np.max(np.abs(recs["p_device_handle"][k] - p)) <= quantum and recs["buttons"][k] == buttons
    # not vacuous: the handle moves, so the round trip's records do not fit a lag of one cycle
    misfit = [np.max(np.abs(rt["p_device_handle"][c + 1] - p)) > quantum for c, p, _ in seen[False][:399]]
    assert sum(misfit) > 100


def test_wall_clock_with_threaded_nodes_keeps_the_grid(tmp_path):
    res, r, _, _ = record(tmp_path / "wall.mcap", 300, realtime=True)
    rec = r.records
    assert res["cycles"] == 300 == len(rec)
    # every deadline is on the 1 ms grid and cycle numbers count skipped periods
    np.testing.assert_array_equal(rec["t_ns"] - rec["t_ns"][0], (rec["cycle"] - rec["cycle"][0]) * MS)
    assert rec["skipped"].sum() == res["skipped"] == rec["cycle"][-1] - 299
    assert np.all(rec["lateness_ns"] >= 0)
    assert np.all(rec["t_read_ns"] > 0) and np.all(rec["t_compute_ns"] > 0)
    # the demonstration begun before the first cycle starts at that cycle's deadline (the host's
    # monotonic clock), not at 1 ms
    (d,) = r.demos
    assert d.start_ns == rec["t_ns"][0] and d.duration_s == pytest.approx((rec["t_ns"][-1] - rec["t_ns"][0]) / 1e9)


def test_wall_clock_takes_the_replies_in_the_slack_and_every_frame_is_counted(tmp_path):
    """Pipelined on the wall clock (threaded nodes answer from their own threads), the loop takes
    the replies as they arrive in the slack (``prefetch``); with it off none are taken there.
    Either way every received frame ends in exactly one of the driver's buckets."""
    taken = {}
    for prefetch in (True, False):
        with TeachSession(TeachConfig(realtime=True, seed=0, prefetch=prefetch), out=tmp_path / f"{prefetch}.mcap") as s:
            res = s.record(1, max_cycles=300)
            assert s.loop.pipelined and s.loop.prefetching is prefetch
            taken[prefetch] = (s.ft.prefetched_frames, s.haptic.prefetched_frames)
            for d in (s.ft, s.haptic):
                st = d.stats
                assert d.frames_in == (d.frames_used + st.bad_frames + st.unknown_frames + st.error_frames
                                       + d.foreign_frames + d.async_frames)
        assert res["cycles"] == 300
        rec = SessionReader(tmp_path / f"{prefetch}.mcap").records
        # what holds on a busy machine too (replies then miss their deadline): a stale sample is
        # flagged and renders no force, and some replies came in time (the path ran)
        stale = (rec["ft_stale"] | rec["haptic_stale"]).astype(bool)
        assert np.all(rec["supervisor_flags"][stale] != 0) and np.all(rec["force_cmd_device"][stale] == 0.0)
        assert not rec["ft_stale"].all() and not rec["haptic_stale"].all()
    assert taken[False] == (0, 0)
    assert sum(taken[True]) > 0


def test_sigterm_closes_the_session_cleanly_with_zero_force(tmp_path):
    out = tmp_path / "term.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "forcelfd", "teleop", "--demos", "1", "--max-demo-s", "60",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    part = part_path(out)  # the session is written under NAME.part until it is closed
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not part.exists() or part.stat().st_size < 200_000):
        time.sleep(0.1)  # wait until the loop has been recording for a while
    assert proc.poll() is None, proc.stderr.read()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "Traceback" not in err and "closed cleanly" in err
    r = SessionReader(out)
    assert not r.truncated
    last = r.records[-1]
    assert np.all(last["force_cmd_device"] == 0.0) and last["supervisor_state"] == State.STOPPED
    np.testing.assert_array_equal(last["q_cmd"], r.records[-2]["q_cmd"])
    assert r.supervisor_events[-1].data["state"] == "stopped" and r.supervisor_events[-1].data["reason"] == "SIGTERM"
    assert r.summary["records"] == len(r.records)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--ft-bus", "socketcan:can0"], "need the wall clock"),
        (["--realtime", "--ft-bus", "bogus:x"], "unknown CAN interface 'bogus'"),
        (["--demos", "0"], "at least 1"),
        (["--device-process"], "--device-process is for --realtime"),
        (["--in-process"], "--in-process is for --realtime"),
        (["--realtime", "--device-process", "--haptic-bus", "socketcan:can1"], "drop the bus arguments"),
        (["--realtime", "--device-process", "--payload", "absent.json"], "cannot read the payload file absent.json"),
        (["--starts", "0.06;x"], "--starts takes points X,Y"),
        (["--starts", "0.5,0.0"], "finite point on the box floor"),
        (["--demos", "1", "--starts", "0.06,0.0;0.06,0.01"], "raise --demos"),
        (["--task", "pouring", "--starts", "0.06,0.0"], "not pouring"),
    ],
)
def test_teleop_bad_arguments_are_one_line_errors(tmp_path, args, message):
    out = subprocess.run([sys.executable, "-m", "forcelfd", "teleop", *args, "--out", str(tmp_path / "s")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and message in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert not (tmp_path / "s").exists()  # nothing written


def test_pouring_records_bottle_labels_and_feels_the_fluid(tmp_path):
    """Known truth: at rest, the compensated wrench is the weight of the fluid in the bottle."""
    path = tmp_path / "pour.mcap"
    with TeachSession(TeachConfig(task="pouring", seed=0), out=path) as s:
        s.record(1, max_cycles=400)
        task = s.runner.task
        fluid_kg = task.levels().counts[0] * task.scene.config.fluid.particle_mass_kg
    r = SessionReader(path)
    (d,) = r.demos
    assert d.labels["bottle"] == 1 and d.labels["fill_level"] == 0 and d.labels["fill_ml"] > 0
    assert r.metadata["task"]["action"] == "q_cmd"
    f_ext = np.linalg.norm(d.array("wrench_ext")[100:, :3], axis=1)
    assert f_ext.mean() == pytest.approx(fluid_kg * G, rel=0.03)


def test_given_starts_put_the_ball_there_and_label_the_demonstrations(tmp_path):
    """--starts (TeachConfig.starts): the last demonstrations start with the ball resting at the
    given points of the box floor, the labels say where, and the teacher empties the box."""
    path = tmp_path / "starts.mcap"
    given = ((0.065, -0.018), (0.075, -0.075))
    with TeachSession(TeachConfig(seed=3, starts=given), out=path) as s:
        runner, placed = s.runner, []
        start = runner.start

        def start_and_look(labels):  # where the ball rests as the demonstration begins
            start(labels)
            placed.append(runner.task.ball_position_box(runner.world)[:2].copy())

        runner.start = start_and_look
        res = s.record(3)
    assert res["successes"] == 3
    np.testing.assert_allclose(placed[1:], given, atol=1e-6)  # the resting ball's centre, box frame
    r = SessionReader(path)
    assert [d.labels["initial_position"] for d in r.demos] == [1, [0.065, -0.018], [0.075, -0.075]]
    assert all(d.labels["success"] for d in r.demos)


def test_training_schedule_puts_given_starts_last():
    from forcelfd.errors import ConfigError
    from forcelfd.task import training_schedule

    s = training_schedule(6, [1, 2], 2, ((0.06, 0.0), (0.07, -0.07)))
    assert s == [1, 2, "random", "random", [0.06, 0.0], [0.07, -0.07]]
    with pytest.raises(ConfigError, match="raise --demos"):
        training_schedule(2, [1], 1, ((0.06, 0.0), (0.07, -0.07)))
    with pytest.raises(ConfigError, match="finite"):
        TeachConfig(starts=((float("nan"), 0.0),))
