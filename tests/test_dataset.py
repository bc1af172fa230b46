"""Training sets from real session files written by SessionWriter."""

import hashlib

import numpy as np
import pytest

from forcelfd.dataset import DatasetConfig, Scaler, load_sessions
from forcelfd.errors import ConfigError, DataError, SessionError
from forcelfd.session import SessionWriter, new_record

MS = 1_000_000


def _write(path, demos, drop=(), nan_at=None, period_ns=MS):
    """demos: [(index, n_records, start_labels, end_labels or None)], back to back at 1 kHz.
    Every signal encodes its record number r so the test can tell which record was taken:
    wrench_ext = r + k/10, dq_cmd = -r, q = 2 r, q_cmd = 3 r."""
    total = sum(d[1] for d in demos)
    recs = new_record(total)
    r = np.arange(total, dtype=float)
    recs["t_ns"] = np.arange(total) * period_ns
    recs["wrench_ext"] = r[:, None] + np.arange(6) / 10
    recs["dq_cmd"] = -r[:, None]
    recs["q"] = 2 * r[:, None]
    recs["q_cmd"] = 3 * r[:, None]
    if nan_at is not None:
        recs["wrench_ext"][nan_at, 2] = np.nan
    w = SessionWriter(path, block=True)
    start = 0
    for idx, n, labels, end in demos:
        recs["demo"][start:start + n] = idx
        w.event("demo_start", t_ns=int(recs["t_ns"][start]), demo=idx, **labels)
        for i in range(start, start + n):
            if i not in drop:
                w.put(recs[i])
        if end is not None:  # a success's time: the demonstration's end, unless given
            span = {"duration_s": (n - 1) * period_ns * 1e-9} if end.get("success") is True else {}
            w.event("demo_end", t_ns=int(recs["t_ns"][start + n - 1]), demo=idx, **(span | end))
        start += n
    w.close()
    return path


@pytest.fixture
def session(tmp_path):
    demos = [
        (0, 1000, {"task": "ball-in-box", "initial_position": 3}, {"success": True}),
        (1, 400, {"task": "ball-in-box", "initial_position": 4}, {"success": False}),
        (2, 600, {"task": "pouring", "fill_level": 1.0}, {"success": True}),
        (3, 300, {"task": "ball-in-box", "initial_position": 5}, None),  # recording stopped inside it
        (4, 500, {"task": "ball-in-box", "initial_position": 6}, {"success": True}),
    ]
    # cycle 500 of demo 0 was skipped by the loop (an overrun)
    return _write(tmp_path / "a.mcap", demos, drop={500})


def test_ball_in_box_at_50_hz_takes_the_latest_record_of_each_tick(session):
    ds = load_sessions([session], DatasetConfig(task="ball-in-box", rate_hz=50.0, wrench_frame="sensor",
                                                velocity_target="instant"))
    assert [d.index for d in ds.demos] == [0, 4]
    assert list(ds.lengths) == [50, 25]  # 1000 ms and 500 ms of records at 20 ms ticks
    d0 = ds.demos[0]
    ticks = np.arange(50) * 20
    expected = np.where(ticks == 500, 499, ticks)  # no record at 500 ms: the one before it
    assert np.array_equal(d0.wrench[:, 0], expected)
    assert np.allclose(d0.wrench[:, 5] - d0.wrench[:, 0], 0.5)
    assert np.array_equal(d0.outputs[:, 3], -expected)
    assert np.array_equal(d0.t_ns, ticks * MS)
    assert d0.state.shape == (50, 0) and d0.labels["initial_position"] == 3
    assert ds.candidate_names == ["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"]
    assert ds.output_names == [f"dq{j}" for j in range(1, 7)]
    assert ds.skipped == ["a.mcap demo 1: labelled success: false", "a.mcap demo 2: task pouring",
                          "a.mcap demo 3: incomplete (no demo_end)"]
    assert ds.sessions == [{"path": str(session), "sha256": hashlib.sha256(session.read_bytes()).hexdigest(),
                            "demos": 2}]


def test_ball_in_box_joint_inputs_are_the_measured_joints_of_each_tick(session):
    """``joint_inputs=(5, 6)``: q5 and q6 of the same record the wrench came from (q = 2 r)."""
    for target in ("instant", "tick-mean"):
        ds = load_sessions([session], DatasetConfig(task="ball-in-box", rate_hz=50.0, wrench_frame="sensor",
                                                    velocity_target=target, joint_inputs=(5, 6)))
        d0 = ds.demos[0]
        assert ds.state_names == ["q5", "q6"] and d0.state.shape == (len(d0), 2)
        np.testing.assert_array_equal(d0.state[:, 0], 2 * d0.wrench[:, 0])  # the same record
        X, names = ds.inputs([0, 4])
        assert names == ["Fx", "Ty", "q5", "q6"] and X.shape == (ds.n_samples, 4)
        np.testing.assert_array_equal(X[: len(d0), 2:], d0.state)


def test_ball_in_box_tick_mean_velocity_is_the_command_step_over_the_tick(tmp_path):
    """The default target: (q_cmd(next tick) - q_cmd(tick)) / (time between the two records);
    the last tick has no next one and is dropped."""
    n = 1000
    recs = new_record(n)
    t_ms = np.arange(n)
    recs["t_ns"] = t_ms * MS
    q_cmd = 0.01 * np.sin(2 * np.pi * 0.7 * t_ms * 1e-3)[:, None] * np.arange(1, 7)
    recs["q_cmd"], recs["dq_cmd"], recs["demo"] = q_cmd, 99.0, 0
    w = SessionWriter(tmp_path / "v.mcap", block=True)
    w.event("demo_start", t_ns=0, demo=0, task="ball-in-box")
    for i in range(n):
        if i != 500:  # a skipped cycle: the tick at 500 ms takes the record of 499 ms
            w.put(recs[i])
    w.event("demo_end", t_ns=int(recs["t_ns"][-1]), demo=0, success=True, duration_s=int(recs["t_ns"][-1]) * 1e-9)
    w.close()
    # the default frame is the task's: the robot's base axes for both, as the paper's
    assert DatasetConfig(task="ball-in-box").wrench_frame == "base" == DatasetConfig(task="pouring").wrench_frame
    cfg = DatasetConfig(task="ball-in-box", rate_hz=50.0, wrench_frame="sensor")
    assert cfg.velocity_target == "tick-mean"
    (d,) = load_sessions(tmp_path / "v.mcap", cfg).demos
    assert len(d) == 49 and np.array_equal(d.t_ns, np.arange(49) * 20 * MS)
    rec_ms = np.where(np.arange(50) * 20 == 500, 499, np.arange(50) * 20)
    want = np.diff(q_cmd[rec_ms], axis=0) / (np.diff(rec_ms)[:, None] * 1e-3)
    assert np.allclose(d.outputs, want, rtol=1e-12, atol=1e-12)
    assert np.all(d.outputs != 99.0)  # not the recorded instantaneous dq_cmd
    # the tick before the skipped record spans 19 ms, the one after it 21 ms
    assert np.isclose(d.outputs[24, 5], 6 * (q_cmd[499, 0] - q_cmd[480, 0]) / 0.019)


def test_action_lag_pairs_the_inputs_at_t_with_the_action_at_t_plus_the_lag(session):
    """action_lag_s = 0.1 at 50 Hz: 5 ticks; input tick k keeps its wrench and time, its action
    is the unlagged set's action of tick k + 5; each demonstration loses its last 5 ticks."""
    base = dict(task="ball-in-box", rate_hz=50.0, wrench_frame="sensor", velocity_target="instant")
    plain = load_sessions(session, DatasetConfig(**base))
    lagged = load_sessions(session, DatasetConfig(**base, action_lag_s=0.1))
    assert DatasetConfig(**base, action_lag_s=0.1).lag_ticks == 5
    assert list(lagged.lengths) == [n - 5 for n in plain.lengths] == [45, 20]
    for a, b in zip(plain.demos, lagged.demos):
        assert np.array_equal(b.wrench, a.wrench[:-5]) and np.array_equal(b.t_ns, a.t_ns[:-5])
        assert np.array_equal(b.outputs, a.outputs[5:])
    # the default tick-mean target is lagged the same way
    tm0, tm = (load_sessions(session, DatasetConfig(task="ball-in-box", rate_hz=50.0, action_lag_s=lag)) for lag in (0.0, 0.06))
    assert np.array_equal(tm.demos[0].outputs, tm0.demos[0].outputs[3:])
    assert np.array_equal(tm.demos[0].wrench, tm0.demos[0].wrench[:-3])
    assert lagged.settings["action_lag_s"] == 0.1
    with pytest.raises(ConfigError, match=r"action_lag_s must be in \[0, 2\] s"):
        DatasetConfig(task="ball-in-box", action_lag_s=-0.1)


def test_failed_demos_can_be_kept(session):
    ds = load_sessions(session, DatasetConfig(task="ball-in-box", rate_hz=50.0, skip_failed=False))
    assert [d.index for d in ds.demos] == [0, 1, 4]


def test_pouring_pairs_inputs_at_t_with_the_command_of_the_next_tick(session):
    ds = load_sessions(session, DatasetConfig(task="pouring", rate_hz=25.0, wrench_frame="sensor"))
    (d,) = ds.demos
    # demo 2 holds records 1400-1999: 15 ticks of 40 ms, the last one has no "next"
    assert len(d) == 14
    r = 1400 + np.arange(14) * 40
    assert np.array_equal(d.state[:, 0], 2 * r)          # q(t)
    assert np.array_equal(d.outputs[:, 0], 3 * (r + 40))  # q_cmd(t + 1 tick)
    assert np.array_equal(d.wrench[:, 0], r)
    X, names = ds.inputs([3, 5])
    # Fz as it was at the first tick (how full the bottle was) is an input throughout
    assert names == ["Tx", "Tz", "Fz@start", "q1", "q2", "q3", "q4", "q5", "q6"]
    assert X.shape == (14, 9) and np.allclose(X[:, 0], r + 0.3)
    assert np.allclose(X[:, 2], 1400 + 0.2) and np.array_equal(X[:, 3], 2 * r)
    # the learned target is the increment over q(t); the policy's output stays q_cmd(t + 1)
    assert ds.relative and np.array_equal(ds.targets()[:, 0], 3 * (r + 40) - 2 * r)
    assert ds.target_names[0] == "q1_step" and ds.output_names[0] == "q1_next"
    absolute = load_sessions(session, DatasetConfig(task="pouring", rate_hz=25.0, wrench_frame="sensor",
                                                    next_target="absolute", start_inputs=()))
    assert not absolute.relative and np.array_equal(absolute.targets(), absolute.outputs())
    assert absolute.inputs([3, 5])[1] == ["Tx", "Tz", "q1", "q2", "q3", "q4", "q5", "q6"]
    with pytest.raises(ConfigError, match="start_inputs must be distinct wrench names"):
        DatasetConfig(task="pouring", start_inputs=("Fw",))
    with pytest.raises(ConfigError, match="next_target must be increment or absolute"):
        DatasetConfig(task="pouring", next_target="delta")
    # an action lag of 2 ticks: from q(t), the step the teacher took at t + 2 ticks
    lagged = load_sessions(session, DatasetConfig(task="pouring", rate_hz=25.0, wrench_frame="sensor",
                                                  action_lag_s=0.08))
    (dl,) = lagged.demos
    assert len(dl) == 12 and np.array_equal(dl.wrench, d.wrench[:-2]) and np.array_equal(dl.state, d.state[:-2])
    assert np.array_equal(lagged.targets(), ds.targets()[2:])  # the increment q_cmd(t+3) - q(t+2)
    assert np.array_equal(dl.outputs[:, 0], 2 * r[:-2] + 3 * (r[2:] + 40) - 2 * r[2:])


def test_base_frame_rotates_the_recorded_wrench_with_the_recorded_pose(tmp_path, rng):
    """The paper's inputs are in the robot's frame: wrench_base = R_world_sensor(q) wrench_ext,
    with R from the recorded q (checked here against Pinocchio's FK computed in the test)."""
    import pinocchio as pin

    from forcelfd.policy import SIGNALS
    from forcelfd.robot import load_arm

    n = 400
    recs = new_record(n)
    recs["t_ns"] = np.arange(n) * MS
    q = np.array([0.0, -1.57, 1.57, -1.57, 0.0, 0.0]) + 0.3 * np.sin(np.arange(n)[:, None] / 50.0 + np.arange(6))
    recs["q"] = q
    recs["wrench_ext"] = rng.normal(size=(n, 6))
    recs["demo"] = 0
    w = SessionWriter(tmp_path / "r.mcap", block=True)
    w.event("demo_start", t_ns=0, demo=0, task="ball-in-box")
    for r in recs:
        w.put(r)
    w.event("demo_end", t_ns=int(recs["t_ns"][-1]), demo=0, success=True, duration_s=int(recs["t_ns"][-1]) * 1e-9)
    w.close()
    ds = load_sessions(tmp_path / "r.mcap", DatasetConfig(task="ball-in-box", rate_hz=50.0, wrench_frame="base"))
    assert ds.wrench_signal == "wrench_base" and ds.demos[0].wrench_signal == "wrench_base"
    assert "wrench_base" in SIGNALS
    arm = load_arm()
    data = arm.new_data()
    d = ds.demos[0]
    idx = (d.t_ns // MS).astype(int)
    for k in (0, 7, 18):  # tick-mean targets: 19 ticks (the last has no next one)
        i = idx[k]
        pin.forwardKinematics(arm.model, data, q[i])
        R = pin.updateFramePlacement(arm.model, data, arm.sensor_frame_id).rotation
        assert np.allclose(d.wrench[k, :3], R @ recs["wrench_ext"][i, :3], atol=1e-12)
        assert np.allclose(d.wrench[k, 3:], R @ recs["wrench_ext"][i, 3:], atol=1e-12)
        # a rotation keeps the norms: nothing was mixed between force and torque
        assert np.isclose(np.linalg.norm(d.wrench[k, :3]), np.linalg.norm(recs["wrench_ext"][i, :3]))


def test_scaler_standardises_and_inverts(rng):
    A = rng.normal([1, -2, 5], [0.1, 3, 0.0], size=(500, 3))
    sc = Scaler.fit(A)
    Z = sc.transform(A)
    assert np.allclose(Z[:, :2].mean(axis=0), 0, atol=1e-12) and np.allclose(Z[:, :2].std(axis=0), 1)
    assert sc.scale[2] == 1.0  # a constant column keeps its units
    assert np.allclose(sc.inverse(Z), A)


def test_folders_are_expanded(tmp_path, session):
    _write(tmp_path / "b.mcap", [(0, 300, {"task": "ball-in-box"}, {"success": True})])
    ds = load_sessions(tmp_path, DatasetConfig(task="ball-in-box", rate_hz=50.0))
    assert [s["path"].rsplit("/", 1)[-1] for s in ds.sessions] == ["a.mcap", "b.mcap"]
    assert len(ds.demos) == 3


def test_a_recording_given_twice_is_read_once(tmp_path, session):
    """The same file named twice, by its folder too, or a copy under another name: its
    demonstrations count once (twice would double their weight in MIFS-U, the HMM and BIC),
    each left-out name noted."""
    import shutil

    once = load_sessions([session], DatasetConfig(task="ball-in-box", rate_hz=50.0))
    copy = shutil.copy(session, tmp_path / "copy.mcap")
    ds = load_sessions([session, tmp_path, session, copy], DatasetConfig(task="ball-in-box", rate_hz=50.0))
    assert len(ds.demos) == len(once.demos) and [s["path"] for s in ds.sessions] == [str(session)]
    assert "a.mcap: named twice, read once" in ds.skipped
    assert "copy.mcap: the same recording as a.mcap, left out" in ds.skipped


BIB = DatasetConfig(task="ball-in-box")


def test_bad_sessions_and_settings(tmp_path, session):
    slow = _write(tmp_path / "slow.mcap", [(0, 100, {"task": "ball-in-box"}, {"success": True})], period_ns=10 * MS)
    with pytest.raises(ConfigError, match=r"rate_hz 200 is above the recording rate \(100 Hz\)"):
        load_sessions(slow, DatasetConfig(task="ball-in-box", rate_hz=200.0))
    with pytest.raises(SessionError, match="does not exist"):
        load_sessions(tmp_path / "missing.mcap", BIB)
    (tmp_path / "empty").mkdir()
    with pytest.raises(SessionError, match="no .mcap"):
        load_sessions(tmp_path / "empty", BIB)
    bad = _write(tmp_path / "nan.mcap", [(0, 200, {"task": "ball-in-box"}, {"success": True})], nan_at=100)
    with pytest.raises(DataError, match="nan.mcap demo 0: wrench_ext holds NaN"):
        load_sessions(bad, BIB)
    only_pouring = _write(tmp_path / "p.mcap", [(0, 200, {"task": "pouring"}, {"success": True})])
    with pytest.raises(DataError, match="no usable ball-in-box demonstrations"):
        load_sessions(only_pouring, BIB)
    with pytest.raises(ConfigError, match="unknown task"):
        DatasetConfig(task="juggling")


def test_end_at_success_drops_what_was_recorded_after_the_labelled_success():
    """``end_at_success``: a successful demonstration's ticks stop at its ``duration_s`` from the
    first record; the rest is the same as without it; a failed one is untouched; a success with
    no duration is refused in one line.  Not given, it is the task's: on for ball-in-box (done
    when the ball is out), off for pouring (a drink goes on after its target)."""
    from forcelfd.dataset import resample

    T = 1000  # 1 s at 1 kHz, the success at 0.8 s: a 0.2 s tail
    t = 5_000_000_000 + np.arange(T, dtype=np.int64) * 1_000_000
    rng = np.random.default_rng(1)
    signals = {"wrench_ext": rng.normal(size=(T, 6)), "q": rng.normal(size=(T, 6)),
               "q_cmd": np.cumsum(rng.normal(size=(T, 6)), axis=0) * 1e-3}
    cut = DatasetConfig(task="ball-in-box", end_at_success=True)
    assert DatasetConfig(task="ball-in-box").end_at_success is True
    assert DatasetConfig(task="pouring").end_at_success is False
    assert resample("x", 0, {"success": True, "duration_s": 0.8}, t, signals, DatasetConfig(task="ball-in-box")) \
        .t_ns[-1] - t[0] == 780_000_000  # the default
    whole = resample("x", 0, {"success": True, "duration_s": 0.8}, t, signals,
                     DatasetConfig(task="ball-in-box", end_at_success=False))
    short = resample("x", 0, {"success": True, "duration_s": 0.8}, t, signals, cut)
    assert len(whole) == 49 and len(short) == 40  # ticks every 20 ms to 0.98 s and to 0.8 s, less the last's target
    assert short.t_ns[-1] - t[0] == 780_000_000 and np.all(short.t_ns - t[0] <= 800_000_000)
    assert np.array_equal(short.wrench, whole.wrench[:40]) and np.array_equal(short.outputs, whole.outputs[:40])
    failed = resample("x", 0, {"success": False, "duration_s": 0.8}, t, signals, cut)
    assert len(failed) == len(whole)
    with pytest.raises(DataError, match="duration_s label.*--no-end-at-success"):
        resample("x", 0, {"success": True}, t, signals, cut)
    with pytest.raises(ConfigError, match="end_at_success"):
        DatasetConfig(task="ball-in-box", end_at_success="yes")
