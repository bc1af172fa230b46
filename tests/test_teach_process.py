"""Interactive teaching on the wall clock with the devices in their own process (``forcelfd teach
--realtime``, the default wiring there): a real child process with the MuJoCo world, the
intervening scripted teacher and the simulated CAN nodes; real UDP CAN frames between the
processes; the learners, the arbitration and the session writer in this one.

What crosses the boundary is what hardware would carry: the demonstration request reaches the
teacher as the cue in the handle's force (loop -> device over the haptic bus, felt by
:class:`forcelfd.app.interactive.CueFeel`), the take-over reaches the loop as the handle's
button (device -> loop over the same bus), trial starts and ends over the demonstration pipe.
Nothing here is timed: on a busy machine stale samples trip the supervisor and each trip resets
the arbitration, so only bounds that hold whatever the machine does are asserted.  Budget: two
trials of up to 4 s on the wall clock and a refit, after the payload's identification and the
device process's start."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest

from forcelfd.app.interactive import CueFeel, InteractiveConfig, InteractiveSession
from forcelfd.arbitration import TEACHER, ArbitrationConfig
from forcelfd.confidence import CalibrationConfig
from forcelfd.errors import ConfigError
from forcelfd.safety import Flag
from forcelfd.session import SessionReader
from forcelfd.teaching import teaching_profile
from test_interactive import _check_control_per_cycle

TRIAL_S = 4.0
NO_STEP = int(Flag.NONFINITE | Flag.HAPTIC_STALE | Flag.ARM_STALE | Flag.EMERGENCY)  # forcelfd.loop: no teleop step


@pytest.fixture(scope="module")
def taught(teach_policy):
    """Two device-process trials in which the default holds (GMRa's confidence as the plain CDF,
    the default at 0.999), requests, and the teacher answers through the bus; GMRa is refitted
    between them in this process."""
    folder = teach_policy
    cfg = InteractiveConfig(learners=("gmra",), arbitration=ArbitrationConfig(default_confidence=0.999),
                            calibration=CalibrationConfig(reference_quantile=1.0), max_trial_s=TRIAL_S,
                            realtime=True)
    out = folder / "process.mcap"
    with InteractiveSession(str(folder / "policy.json"), [folder / "sessions"], cfg, seed=3, out=out) as s:
        assert s.config.device_process and s.runner is None  # the trials' runner is in the other process
        results = s.trials([4, 4], [11, 12])
        takeovers = s.takeovers
        pid = s.session.devices.proc.pid
        refits, corrections = s.refits, len(s.corrections)
    return results, takeovers, SessionReader(out), pid, folder, (refits, corrections), s.session.devices.bye.get("lag_steps")


def test_the_trial_runs_in_the_device_process_and_records_who_was_in_control(taught):
    import os

    results, _, reader, pid, folder, (refits, corrections), _ = taught
    assert pid != os.getpid() and reader.metadata["clock"]["devices"] == "own process"
    assert reader.metadata["teaching"]["learners"] == ["gmra"]
    assert len(reader.demos) == len(results) == 2
    blind_s = 0.0
    for r, demo in zip(results, reader.demos):
        # the loop's arbitration statistics cover the trial's cycles (its begin to its end) but
        # those whose inputs stopped the teleop stage (a stale device on a busy machine), and the
        # record's field agrees with them but in a supervisor fault's cycles (the fault resets
        # the arbitration to the default after the cycle's step was counted)
        rec = demo.records
        blind = int(np.count_nonzero((rec["supervisor_flags"] & NO_STEP) | (rec["supervisor_state"] != 0)))
        assert 0 <= len(demo) - sum(r["cycles"].values()) <= blind
        control = demo.records["control"]
        assert np.isin(control, [0, 1, 2]).all()
        for name, code in (("teacher", 0), ("default", 1), ("gmra", 2)):
            assert abs(int(np.count_nonzero(control == code)) - r["cycles"][name]) <= blind
        blind_s += blind / 1000
    # refits in this process, between the trials and after the last, on the teacher's stretches
    # kept (a stretch broken by supervisor faults on a busy machine may be too short to keep)
    assert bool(refits) == (corrections >= 1)
    for f in refits:
        assert f["ok"] and f["loglik_per_sample_after"] >= f["loglik_per_sample_before"] - 1e-6
    conf = [e for e in reader.events if e.kind == "confidence"]
    assert len(conf) > 50 and all(0.0 <= e.data["gmra"] <= 1.0 for e in conf if e.data["gmra"] is not None)
    # written in the slack on the wall clock, each at its tick's time: in order, one a 50 Hz tick
    # at most (a supervisor fault's cycles do not step the learners: their ticks come later)
    t = np.array([e.t_ns for e in conf])
    assert (np.diff(t) > 0).all() and np.median(np.diff(t)) >= 20_000_000
    profile = teaching_profile(reader)
    teacher_s = sum(r["cycles"]["teacher"] for r in results) / 1000
    assert profile["seconds"]["teacher"] == pytest.approx(teacher_s, abs=0.01 + blind_s)
    assert profile["refits"] == len(refits)
    assert profile["requests"] == len([e for e in reader.events if e.kind == "demo_request"])
    _check_control_per_cycle(reader, profile, tmp=folder)


def test_the_teacher_feels_the_request_and_takes_over_through_the_bus(taught):
    """On any machine: the teacher's grabs reach the loop as the handle's button, and a grab for
    a request comes one reaction delay after the cue was felt.  A supervisor fault zeroes the
    force at once (the cue too), and a device process that falls behind samples the handle's
    force irregularly, so that a request is answered is asserted when a cue went out whole
    (no fault, no skipped period in its pulse) to a device process that never fell behind."""
    results, takeovers, reader, _, _, _, lag_steps = taught
    # (a fault resets the default's count to a request: under faults every 0.1 s none is made)
    assert takeovers and set(t["reason"] for t in takeovers) <= {"request", "stall", "patience"}
    # the device process's record of them came with each trial's end
    assert [t for r in results for t in r["takeovers"]] == takeovers
    # in the device process: each grab for a request one reaction delay after the cue was felt
    for t in takeovers:
        if t["reason"] == "request":
            assert t["reaction_delay_s"] <= t["after_request_s"] <= t["reaction_delay_s"] + 0.002
    cfg = ArbitrationConfig()
    w = 2 * math.pi * cfg.cue_hz
    whole = grabbed = 0
    for r, demo in zip(results, reader.demos):
        rec = demo.records
        # device -> loop: the teacher's cycles begin with the handle's button, read off the bus
        teacher = rec["control"] == TEACHER
        clutch = (rec["buttons"] & (1 << cfg.takeover_bit)) != 0
        starts = np.flatnonzero(np.diff(teacher.astype(int)) == 1) + 1
        assert clutch[starts].all()
        # (a trial that faults every 0.1 s on a busy machine makes no request and may see no
        # grab at all: one CI run beside a replay on the 2 cores had none in one of the two)
        grabbed += len(starts)
        # loop -> device: a request's pulse that went out whole carries the cue, a sine of
        # cue_force_n at cue_hz along the device's z (least squares over the pulse's cycles)
        requests = [e.t_ns for e in reader.events if e.kind == "demo_request" and demo.t_ns[0] <= e.t_ns <= demo.t_ns[-1]]
        for t_req in requests:
            pulse = (rec["t_ns"] >= t_req) & (rec["t_ns"] < t_req + int(cfg.cue_s * 1e9))
            if (rec["supervisor_state"][pulse] != 0).any() or rec["skipped"][pulse].any():
                continue
            whole += t_req < demo.t_ns[-1] - 500_000_000  # and early enough to be answered in the trial
            t = (rec["t_ns"][pulse] - t_req) * 1e-9
            basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
            coef, *_ = np.linalg.lstsq(basis, rec["force_cmd_device"][pulse][:, 2], rcond=None)
            assert math.hypot(coef[0], coef[1]) == pytest.approx(cfg.cue_force_n, rel=0.2)
        # no grab for a request sooner than the teacher's reaction delay after the trial's
        # first request (a cue is felt after it was sent; the device process's world never
        # runs ahead of the wall clock)
        grabs = [t for t in r["takeovers"] if t["reason"] == "request"]
        if grabs and requests:
            first = np.flatnonzero(rec["t_ns"][starts] >= requests[0])
            assert first.size and rec["t_ns"][starts[first[0]]] - requests[0] >= grabs[0]["reaction_delay_s"] * 1e9
    assert grabbed >= 1  # the takeovers above reached the loop
    if whole and lag_steps == 0:
        assert any(t["reason"] == "request" for t in takeovers)


def test_the_cue_is_felt_and_a_step_or_the_feedback_is_not():
    """CueFeel on known signals, quantised as the haptic bus carries force (0.02 N): the cue's
    pulse is felt about one of its periods in, on top of feedback as well; a release's step of
    8 N, feedback at 7.5-12 Hz and a random walk never."""
    arb = ArbitrationConfig()
    f = np.zeros(6)
    feel = CueFeel(lambda: f, arb, arb.cue_force_n)

    def felt(signal):
        feel.reset()
        out = []
        for k, x in enumerate(signal):
            f[2] = round(x / 0.02) * 0.02
            out.append(feel.requesting(k * 1_000_000))
        return np.array(out)

    t = np.arange(3000) * 1e-3
    pulse = np.where((t >= 0.5) & (t < 0.5 + arb.cue_s), arb.cue_force_n * np.sin(2 * np.pi * arb.cue_hz * (t - 0.5)), 0)
    feedback = 6 * np.sin(2 * np.pi * 7.5 * t) + 2 * np.sin(2 * np.pi * 12 * t)
    for signal in (pulse, pulse + feedback):
        o = felt(signal)
        first = int(np.argmax(o))
        assert o.any() and 500 + 20 <= first <= 500 + 1000 / arb.cue_hz + 15
        # the request stands until a repetition and a pulse without a felt pulse have passed
        assert o[first:500 + int((arb.cue_s + arb.cue_every_s) * 1000)].all() and not o[-1]
    assert not felt(np.where(t < 1.0, 8.0, 0.0)).any()
    assert not felt(feedback).any()
    assert not felt(np.cumsum(np.random.default_rng(0).normal(0, 0.05, t.size))).any()
    # answered: the standing request is gone, and the same pulse does not raise it again
    feel.reset()
    o = []
    for k in range(900):
        f[2] = pulse[k]
        o.append(feel.requesting(k * 1_000_000))
        if k == 560:
            assert o[-1]
            feel.answered()
    assert not any(o[561:])


def test_a_request_felt_while_holding_is_answered_by_the_holding():
    """A pulse felt while the hand already holds the handle (a supervisor fault hands the loop
    to the default, which requests, while the teacher steers) is answered by that holding: once
    the hand lets go it does not grab for it; a pulse felt after the release is answered one
    reaction delay after it was felt.  The real :class:`InteractiveRunner`, :class:`CueFeel`
    and :class:`~forcelfd.tasks.interventions.Intervention` on a clock of 1 ms periods."""
    from types import SimpleNamespace

    from forcelfd.app.interactive import InteractiveRunner
    from forcelfd.tasks.interventions import Intervention, InterventionConfig

    arb = ArbitrationConfig()
    f = np.zeros(6)
    teacher = SimpleNamespace(delay_ns=175_000_000)

    class SteerOnce(Intervention):  # the task's own reason to take the handle, once, at 0.1 s
        def rule(self, t_ns):
            if t_ns >= 100_000_000 and not getattr(self, "_done", False):
                self._done = True
                return "stall"
            return None

    world = SimpleNamespace(time_ns=0)
    trials = SimpleNamespace(world=world, inner=SimpleNamespace(teacher=teacher, teacher_step=lambda: "hand"),
                             start=lambda labels: None)
    rule = SteerOnce(teacher, InterventionConfig(steer_s=1.5))
    runner = InteractiveRunner(trials, CueFeel(lambda: f, arb, arb.cue_force_n), rule)
    runner.start({})
    pulses = (0.3, 2.5)  # the first while the hand steers (0.1-1.6 s), the second after it let go
    held = []
    for k in range(4000):
        world.time_ns = t = k * 1_000_000
        s = t * 1e-9
        f[2] = sum(arb.cue_force_n * math.sin(2 * math.pi * arb.cue_hz * (s - p)) for p in pulses
                   if p <= s < p + arb.cue_s)
        held.append(runner.teacher_step() == "hand")
    assert [t["reason"] for t in runner.takeovers] == ["stall", "request"]
    grab = runner.takeovers[1]
    assert grab["t_s"] >= pulses[1] + grab["reaction_delay_s"]
    assert grab["reaction_delay_s"] <= grab["after_request_s"] <= grab["reaction_delay_s"] + 0.002
    assert not any(held[1601:int(pulses[1] * 1000)])  # no grab for the pulse felt while steering


def test_bad_wiring_is_one_line(teach_policy, tmp_path):
    with pytest.raises(ConfigError, match="--realtime"):
        InteractiveConfig(in_process=True)
    with pytest.raises(ConfigError, match="--in-process"):
        InteractiveConfig(dagger=True, teacher=False, realtime=True)
    from forcelfd.app.device_process import ProcessTeachSession
    from forcelfd.app.teach import TeachConfig

    with pytest.raises(ConfigError, match="no bus arguments"):
        ProcessTeachSession(TeachConfig(realtime=True, haptic_bus="socketcan:can1", payload=None))
    folder = teach_policy
    out = tmp_path / "t.mcap"
    cmd = [sys.executable, "-m", "forcelfd", "teach", "--policy", str(folder / "policy.json"), "--demos",
           str(folder / "sessions"), "--trials", "1", "--out", str(out)]
    for extra, words in ((["--in-process"], "--realtime"), (["--device-process"], "--realtime"),
                         (["--realtime", "--dagger"], "--in-process")):
        p = subprocess.run(cmd + extra, capture_output=True, text=True, timeout=120)
        assert p.returncode != 0 and words in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert not out.exists()



def test_a_tick_prepared_in_the_slack_is_the_same_tick(teach_policy):
    """``PolicySource.prepare_tick`` (the wall clock's slack task) steps the controller before
    the tick's cycle on the observation the tick would use: the commands, the ticks' outputs and
    confidences are those of the same source stepping at the tick, to the bit; a slack too short
    for the step leaves it to the tick."""
    from forcelfd.app.interactive import _NoHold
    from forcelfd.confidence import LikelihoodConfidence
    from forcelfd.control import PolicySource
    from forcelfd.dataset import DatasetConfig, load_sessions
    from forcelfd.learners import GMRaLearner, SOGPLearner, SOGPLearnerConfig
    from forcelfd.policy import Policy
    from forcelfd.refine import training_arrays
    from forcelfd.registry import get_task
    from forcelfd.robot import load_arm, sensor_rotations

    folder = teach_policy
    policy = Policy.load(folder / "policy.json")
    Xs, Ys = training_arrays(policy, load_sessions([folder / "sessions"], DatasetConfig(task="ball-in-box")))
    arm = load_arm()
    teleop = get_task("ball-in-box").default_teleop()
    reader = SessionReader(next((folder / "sessions").glob("*.mcap")))
    rec = reader.demos[0].records[:400]

    def run(make, prepare, slack_ns=10**12):
        src = PolicySource(make(), arm, teleop, _NoHold(0.5), lambda q: sensor_rotations(arm, q)[0])
        ticks = []
        src.add_tick_listener(lambda s, info: ticks.append((info.y.copy(), info.confidence)))
        src.reset(rec["q"][0])
        out = []
        for r in rec:
            out.append(src.step(None, r["q"]).q_target)
            src.observe(r["wrench_ext"], r["q"])
            if prepare:
                src.prepare_tick(time.monotonic_ns() + slack_ns)
        return np.array(out), ticks, src.prepared_ticks

    def gmra():
        return GMRaLearner(Policy.load(folder / "policy.json"), LikelihoodConfidence.fit(policy, Xs))

    def sogp():
        learner = SOGPLearner(policy, SOGPLearnerConfig())
        learner.seed(Xs, Ys)
        return learner

    for make in (gmra, sogp):
        q_at_tick, ticks_at_tick, _ = run(make, False)
        q_prep, ticks_prep, prepared = run(make, True)
        assert len(ticks_prep) == len(ticks_at_tick) == prepared >= 19  # every tick but none lost
        np.testing.assert_array_equal(q_prep, q_at_tick)
        for (y0, c0), (y1, c1) in zip(ticks_at_tick, ticks_prep):
            np.testing.assert_array_equal(y0, y1)
            assert c0 == c1
        q_short, ticks_short, prepared = run(make, True, slack_ns=-1)  # no slack left: at the tick
        assert prepared == 0 and len(ticks_short) == len(ticks_at_tick)
        np.testing.assert_array_equal(q_short, q_at_tick)
