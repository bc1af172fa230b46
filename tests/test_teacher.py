"""The scripted teacher: it empties the box through teacher -> TeleopMapping -> SimArm -> World
from the ten positions and random ones, is reproducible by seed, differs between seeds, and
has the human traits it claims (reaction delay, tremor band, clutch)."""

import numpy as np
import pytest
from scipy import signal

from forcelfd.errors import ConfigError
from forcelfd.robot import load_arm
from forcelfd.teleop import TeleopConfig, TeleopMapping
from forcelfd.tasks import rollout
from forcelfd.tasks.ball_in_box import make_world, recommended_teleop
from forcelfd.tasks.teacher import BallInBoxTeacher, BallInBoxView, TeacherConfig
from forcelfd.tasks.world import SimArm


@pytest.fixture(scope="module")
def rig():
    world, task = make_world()
    teleop = recommended_teleop()
    return world, task, SimArm(world), TeleopMapping(load_arm(), teleop), teleop


def test_teacher_takes_the_ball_out_from_each_position_through_the_teleop_mapping(rig):
    world, task, arm, mapping, teleop = rig
    teacher = BallInBoxTeacher(teleop=teleop)
    for i, start in enumerate(list(range(1, 11)) + ["random"] * 2):
        r = rollout.teach(world, task, teacher, mapping, arm, start=start, seed=20 + i, max_s=10.0, tail_s=0.0, record=False)
        assert r.success, f"teacher failed from {start} (seed {20 + i})"


def test_same_seed_same_demonstration_other_seed_another(rig):
    world, task, arm, mapping, teleop = rig
    teacher = BallInBoxTeacher(teleop=teleop)
    runs = [rollout.teach(world, task, teacher, mapping, arm, start=3, seed=s, max_s=8.0) for s in (5, 5, 6)]
    a, b, c = runs
    assert a.success and c.success
    assert np.array_equal(a.q, b.q) and np.array_equal(a.wrench_sensor, b.wrench_sensor)
    n = min(len(a.q), len(c.q))
    assert np.abs(a.q[:n] - c.q[:n]).max() > 1e-3  # another demonstration, not a replay


def _still_view(x=-0.083, y=0.0, out=False):
    return BallInBoxView(np.array([x, y, 0.015]), np.eye(3), out)


def test_reaction_delay_then_the_hand_moves_at_a_limited_rate():
    cfg = TeacherConfig(tremor_amplitude_m=0.0, tremor_amplitude_rad=0.0, seed=2)
    teacher = BallInBoxTeacher(cfg, TeleopConfig())
    delay_ns = teacher.delay_ns
    assert 0.15e9 <= delay_ns <= 0.25e9
    angles = []
    for k in range(600):
        cmd = teacher.step(k * 1_000_000, _still_view())
        angles.append(np.arccos(np.clip((np.trace(cmd.R_device_handle) - 1) / 2, -1, 1)))
    angles = np.array(angles)
    first = np.flatnonzero(angles > 1e-9)[0]
    assert first * 1_000_000 >= delay_ns and (first - 1) * 1_000_000 <= delay_ns + 1_000_000
    rate = np.diff(angles).max() / 1e-3
    bound = teacher.strategy.tilt_rate * teacher.speed * (1 + 0.5 * cfg.speed_variation) / teacher.rotation_scale_belief
    assert rate <= bound * (1 + 1e-9)


def test_tremor_is_in_the_physiological_band_and_the_clutch_is_held():
    cfg = TeacherConfig(tremor_amplitude_m=2e-4, seed=11)
    teacher = BallInBoxTeacher(cfg, TeleopConfig())
    P, buttons = [], []
    for k in range(4000):
        cmd = teacher.step(k * 1_000_000, _still_view(out=True))
        P.append(cmd.p_device_handle)
        buttons.append(cmd.buttons)
    P = np.array(P)
    f, pxx = signal.welch(P[:, 0] - P[:, 0].mean(), fs=1000.0, nperseg=2048)
    assert 7.0 <= f[np.argmax(pxx)] <= 13.0
    assert 0.1 * cfg.tremor_amplitude_m < P[:, 0].std() < cfg.tremor_amplitude_m
    buttons = np.array(buttons)
    engage = int(cfg.engage_after_s * 1000)
    assert np.all(buttons[:engage] == 0) and np.all(buttons[engage:] == 1)


def test_demonstrations_differ_in_their_traits():
    t = BallInBoxTeacher(TeacherConfig(), TeleopConfig())
    traits = []
    for seed in range(6):
        t.reset(seed)
        traits.append((t.delay_ns, t.speed, t.rotation_scale_belief))
    traits = np.array(traits, dtype=float)
    assert len(np.unique(traits[:, 0])) == 6
    assert np.all(np.abs(traits[:, 1] - 1) <= 0.25) and np.all(np.abs(traits[:, 2] - 1) <= 0.1)


def test_bad_teacher_config_is_refused():
    with pytest.raises(ConfigError, match="reaction_delay_s"):
        TeacherConfig(reaction_delay_s=(0.3, 0.1))
    with pytest.raises(ConfigError, match="speed_variation"):
        TeacherConfig(speed_variation=1.5)
