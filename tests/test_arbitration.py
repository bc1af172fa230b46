"""Confidence arbitration: seed 001's matrix, takeover by button and push, the demonstration
request and its cue within the renderer's clamp, hand-overs without a jolt, learning pairs."""

import numpy as np
import pytest

from forcelfd.app.replay import ReplayConfig
from forcelfd.arbitration import DEFAULT, TEACHER, ArbitratedSource, ArbitrationConfig, Arbitrator, CueRenderer
from forcelfd.control import PolicySource
from forcelfd.errors import ConfigError
from forcelfd.interfaces import HandleCommand
from forcelfd.rendering import ForceRenderer, RenderConfig
from forcelfd.robot import load_arm
from forcelfd.teleop import TeleopConfig, TeleopMapping

Q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])


class ConstantController:
    """A controller of the PolicySource interface: a constant joint velocity, a set confidence."""

    output = "velocity"

    def __init__(self, velocity, confidence, rate_hz=50.0):
        self.v, self.conf, self.rate_hz = np.asarray(velocity, dtype=float), confidence, rate_hz
        self.x = None

    def reset(self):
        self.x = None

    def step(self, wrench_ext, q, R_world_sensor):
        self.x = np.r_[wrench_ext[:3], q[:1]]
        return self.v.copy(), self.conf


@pytest.fixture(scope="module")
def arm():
    return load_arm()


def _source(arm, controllers, config=ArbitrationConfig(), events=None):
    teleop_cfg = TeleopConfig()
    mapping = TeleopMapping(arm, teleop_cfg)
    replay = ReplayConfig(task="ball-in-box", confidence_threshold=0.0, workspace_rad=3.0)
    learners = [PolicySource(c, arm, teleop_cfg, replay, lambda q: np.eye(3)) for c in controllers]
    src = ArbitratedSource(mapping, learners, config, names=[f"l{k}" for k in range(len(learners))],
                           on_event=(lambda kind, **kw: events.append((kind, kw))) if events is not None else None)
    src.reset(Q0)
    return src


def _handle(t_ns, buttons=0, p=(0.0, 0.0, 0.0)):
    return HandleCommand(t_ns, np.array(p, dtype=float), np.eye(3), buttons)


def _run(src, n, start=0, buttons=0, p=(0.0, 0.0, 0.0), on_cycle=None):
    out = []
    for k in range(start, start + n):
        src.observe(np.zeros(6), src.q_target)
        cmd = src.step(_handle(k * 1_000_000, buttons, p), src.q_target)
        out.append((src.source, cmd.q_target, cmd.dq_cmd))
        if on_cycle is not None:
            on_cycle(k)
    return out


def test_the_arbitration_matrix_of_seed_001():
    a = Arbitrator(ArbitrationConfig(min_dwell_s=0.0, learner_margin=0.0), 0.001)
    assert a.decide(True, [0.9]) == TEACHER and a.decide(True, [0.0]) == TEACHER
    assert a.decide(False, [0.9]) == 2
    assert a.decide(False, [0.05]) == DEFAULT
    assert a.decide(False, [0.1]) == 2  # at the default's confidence the learner acts
    assert a.decide(False, [0.3, 0.6]) == 3  # the most confident learner
    assert a.decide(False, [None]) == DEFAULT


def test_a_learner_keeps_control_from_another_within_the_margin():
    a = Arbitrator(ArbitrationConfig(min_dwell_s=0.0, learner_margin=0.05), 0.001)
    assert a.decide(False, [0.6, 0.5]) == 2
    assert a.decide(False, [0.6, 0.64]) == 2  # within the margin: no trade
    assert a.decide(False, [0.6, 0.66]) == 3
    assert a.decide(False, [0.08, 0.05]) == DEFAULT  # the margin never lifts a learner over the default


def test_dwell_keeps_a_learner_from_chattering_but_not_the_teacher_out():
    a = Arbitrator(ArbitrationConfig(min_dwell_s=0.05), 0.001)
    a.decide(False, [0.5])
    assert a.source == 2
    seq = [a.decide(False, [0.5 if k % 2 else 0.05]) for k in range(40)]
    assert set(seq) == {2}  # switching back and forth every cycle is held off
    assert a.decide(True, [0.5]) == TEACHER


def test_unchanged_confidences_give_the_decisions_of_a_full_evaluation():
    """``decide(..., changed=False)`` (the cycles between the learners' ticks) against the
    same sequence decided in full every cycle: confidences that change only at random ticks,
    a teacher who comes and goes, dwell and margin in play, two learners and the default."""
    rng = np.random.default_rng(27)
    cfg = ArbitrationConfig(min_dwell_s=0.004, learner_margin=0.05)
    for _ in range(40):
        full, lean = Arbitrator(cfg, 0.001), Arbitrator(cfg, 0.001)
        conf, present, fresh = [None, None], False, True
        for k in range(300):
            if rng.random() < 0.15:  # a tick: new confidences, about the default's and the margin
                conf = [None if rng.random() < 0.05 else float(rng.choice([0.05, 0.1, 0.12, 0.5, 0.53, 0.6]))
                        for _ in conf]
                fresh = True
            if rng.random() < 0.03:
                present = not present
            if rng.random() < 0.01:  # a fault's reset
                full.reset(), lean.reset()
            assert lean.decide(present, conf, fresh) == full.decide(present, conf), k
            fresh = False


def test_low_confidence_hands_to_the_default_which_requests_a_demonstration(arm):
    events = []
    ctrl = ConstantController(np.full(6, 0.05), 0.8)
    src = _source(arm, [ctrl], events=events)
    rows = _run(src, 400)
    assert rows[-1][0] == 2  # the learner acts
    moved = rows[-1][1] - Q0
    assert np.all(moved > 0.01)
    ctrl.conf = 0.02
    rows = _run(src, 600, start=400)
    assert rows[-1][0] == DEFAULT and src.requesting
    kinds = [k for k, _ in events]
    assert "demo_request" in kinds and kinds.count("control") >= 2
    held = rows[-1][1]
    assert np.allclose(rows[-50][1], held) and np.allclose(rows[-1][2], 0.0)  # the default holds


def test_the_supervisors_holds_do_not_keep_the_teacher_from_being_asked(arm):
    """The loop resets its source on every cycle the supervisor is not active (a stale sample
    on a loaded machine).  While the default holds, its hold goes on across such resets: the
    request comes once it has held ``request_after_s`` in all, once, and a new trial starts
    the count afresh.  A learner in control still hands to the default at a reset."""
    events = []
    ctrl = ConstantController(np.zeros(6), 0.02)  # never confident: the default holds
    src = _source(arm, [ctrl], events=events)
    need = int(round(ArbitrationConfig().request_after_s / 1e-3))
    for k in range(0, 3 * need, 30):  # a fault every 30 cycles, well within the request's wait
        _run(src, 30, start=k)
        src.reset(src.q_target)
    requests = [kw for kind, kw in events if kind == "demo_request"]
    assert len(requests) == 1 and need < requests[0]["cycle"] <= need + 31 and src.requesting
    src.new_trial()
    assert not src.requesting
    _run(src, need // 2, start=3 * need)
    assert not src.requesting and len([1 for kind, _ in events if kind == "demo_request"]) == 1
    ctrl.conf = 0.9
    _run(src, 50, start=4 * need)
    assert src.source == 2
    src.reset(src.q_target)
    assert src.source == DEFAULT and not src.requesting


def test_a_faults_reset_and_the_resume_after_it_are_not_hand_overs(arm):
    """A learner in control, a supervisor fault every 20 cycles (the loop resets its source):
    the arm goes back to the learner at the next good cycle, a ``control`` event with
    ``reason`` "resume", and the trial's hand-overs count only the arbitration's own decisions.
    After a fault the teacher's take-over, and later hand-overs by confidence, still count."""
    events = []
    ctrl = ConstantController(np.full(6, 0.01), 0.8)
    src = _source(arm, [ctrl], events=events)
    _run(src, 50)
    assert src.source == 2 and src.stats.hand_overs == 1  # the default's start to the learner
    for k in range(50, 450, 20):
        src.reset(src.q_target)  # a fault
        _run(src, 20, start=k)
        assert src.source == 2
    assert src.stats.hand_overs == 1 and src.stats.teacher_takeovers == 0
    reasons = [kw.get("reason") for kind, kw in events if kind == "control"]
    assert reasons.count("reset") == 20 and reasons.count("resume") == 20
    ctrl.conf = 0.02  # not confident: the arbitration hands to the default
    _run(src, 600, start=450)
    assert src.source == DEFAULT and src.stats.hand_overs == 2
    ctrl.conf = 0.8
    _run(src, 100, start=1050)
    assert src.source == 2 and src.stats.hand_overs == 3  # back to the learner by its confidence
    src.reset(src.q_target)
    _run(src, 10, start=1150, buttons=1)  # the teacher takes over after the fault: counted
    assert src.source == TEACHER and src.stats.hand_overs == 4 and src.stats.teacher_takeovers == 1


@pytest.mark.parametrize("blend_s", [0.1, 0.3])
def test_a_hand_over_ramps_the_velocity(arm, blend_s):
    v = np.array([0.1, -0.08, 0.06, 0.1, -0.1, 0.1])
    ctrl = ConstantController(v, 0.8)
    src = _source(arm, [ctrl], ArbitrationConfig(blend_s=blend_s, min_dwell_s=0.0))
    rows = _run(src, 1000)[-1:]  # the learner at its constant velocity, blend done
    ctrl.conf = 0.0
    rows += _run(src, 2 * int(blend_s * 1000) + 50, start=1000)
    dq = np.array([r[2] for r in rows])
    jolt = np.abs(np.diff(dq, axis=0)).max(axis=0)
    dt = 0.001
    assert np.all(jolt <= 1.5 * np.abs(v) * dt / blend_s + 1e-9)
    assert np.allclose(dq[-1], 0.0)  # the default holds at the end


def test_without_a_ramp_the_same_hand_over_jolts(arm):
    v = np.array([0.1, -0.08, 0.06, 0.1, -0.1, 0.1])
    ctrl = ConstantController(v, 0.8)
    src = _source(arm, [ctrl], ArbitrationConfig(blend_s=0.0, min_dwell_s=0.0))
    rows = _run(src, 300)[-1:]
    ctrl.conf = 0.0
    rows += _run(src, 50, start=300)
    dq = np.array([r[2] for r in rows])
    assert np.allclose(np.abs(np.diff(dq, axis=0)).max(axis=0), np.abs(v))


def test_the_teacher_takes_over_by_button_and_by_a_push(arm):
    cfg = ArbitrationConfig(push_deadband_n=3.0, handle_stiffness_n_m=300.0)  # 10 mm
    src = _source(arm, [ConstantController(np.zeros(6), 0.9)], cfg)
    _run(src, 100)
    assert src.source == 2
    _run(src, 10, start=100, buttons=1)
    assert src.source == TEACHER
    _run(src, 300, start=110)
    assert src.source == 2  # released: the learner again
    _run(src, 10, start=410, p=(0.0, 0.008, 0.0))  # 2.4 N: within the deadband
    assert src.source == 2
    _run(src, 10, start=420, p=(0.0, 0.02, 0.0))  # 6 N
    assert src.source == TEACHER


def test_the_teacher_hand_over_is_continuous(arm):
    """The learner moves, the teacher grabs the handle where it rests: no step in the command."""
    v = np.array([0.05, 0.0, 0.0, 0.05, 0.0, 0.05])
    src = _source(arm, [ConstantController(v, 0.9)], ArbitrationConfig(blend_s=0.2, min_dwell_s=0.0))
    before = _run(src, 500)
    after = _run(src, 400, start=500, buttons=1)
    q = np.array([r[1] for r in before + after])
    assert np.abs(np.diff(q, axis=0)).max() <= np.abs(v).max() * 0.001 * 1.5 + 1e-12
    assert after[-1][0] == TEACHER and np.allclose(after[-1][2], 0.0, atol=1e-9)


def test_learning_pairs_carry_the_executed_tick_mean_and_who_executed_it(arm):
    v = np.array([0.02, 0.0, -0.02, 0.0, 0.0, 0.01])
    pairs = []
    src = _source(arm, [ConstantController(v, 0.9)], ArbitrationConfig(blend_s=0.0, min_dwell_s=0.0))
    src.add_learning_listener(lambda x, y, who, q: pairs.append((x, y, who)))
    _run(src, 400)
    assert len(pairs) >= 15 and all(p[2] == "l0" for p in pairs[2:])
    assert np.allclose(pairs[-1][1], v)  # the learner in control: its velocity, the tick's mean
    cfg = ArbitrationConfig(blend_s=0.0, min_dwell_s=0.0, learn_from=("teacher",))
    src = _source(arm, [ConstantController(v, 0.9)], cfg)
    pairs.clear()
    src.add_learning_listener(lambda x, y, who, q: pairs.append(who))
    _run(src, 400)
    assert pairs == []


def test_the_cue_pulses_within_the_renderers_clamp(arm):
    rc = RenderConfig(max_force_n=2.0)
    src = _source(arm, [ConstantController(np.zeros(6), 0.0)], ArbitrationConfig(cue_force_n=5.0, cue_s=0.2))
    clock = {"t": 0}
    cue = CueRenderer(ForceRenderer(rc), src, lambda: clock["t"])
    forces = []

    def render(k):
        clock["t"] = k * 1_000_000
        forces.append(cue.render(np.array([0, 0, -30.0, 0, 0, 0]), np.eye(3), active=False))

    _run(src, 2500, on_cycle=render)
    f = np.array(forces)
    norms = np.linalg.norm(f[:, :3], axis=1)
    assert src.requesting and norms.max() > 1.0
    assert norms.max() <= rc.max_force_n + 1e-12
    assert np.abs(np.diff(f[:, :3], axis=0)).max() <= rc.max_force_rate_n_s * rc.dt_s + 1e-9
    assert np.all(norms[400:2000] < 1e-12)  # one pulse of 0.2 s, the next 2 s later


def test_bad_config_is_refused():
    with pytest.raises(ConfigError):
        ArbitrationConfig(default_confidence=1.0)
    with pytest.raises(ConfigError):
        ArbitrationConfig(learn_from=("everyone",))
    with pytest.raises(ConfigError):
        ArbitrationConfig(blend_s=-1)
