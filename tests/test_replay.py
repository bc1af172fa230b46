"""Replay: a policy in the teacher's place in the real teleop loop (simulated CAN nodes, MuJoCo,
compensation, FIR, supervisor), the 1 kHz interpolation and clamps, the confidence hold.

Budget: about 40 s on the 2-core machine (one small training set of four demonstrations)."""

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.distance import mahalanobis
from scipy.stats import chi2

from forcelfd.dataset import DatasetConfig, load_sessions
from forcelfd.errors import ConfigError
from forcelfd.hmm import HMMConfig
from forcelfd.learn import TrainSettings
from forcelfd.policy import Policy
from forcelfd.app.experiments import record_training_set, train_policy
from forcelfd.app.replay import ControllerSpec, ReplayConfig, TrialSpec, run_trial
from forcelfd.control import InputNovelty, PolicyController, PolicySource
from forcelfd.robot import load_arm
from forcelfd.session import SessionReader
from forcelfd.teleop import TeleopConfig


@pytest.fixture(scope="module")
def trained():
    """Five scripted-teacher demonstrations from position 4 and a small GMRa policy (in a
    folder of its own: pytest prunes old tmp_path folders when other sessions start)."""
    with tempfile.TemporaryDirectory(prefix="forcelfd-replay-") as tmp:
        folder = Path(tmp)
        files, teacher = record_training_set(folder / "sessions", 5, seed=1, n_jobs=2, positions=[4], max_demo_s=6)
        train_policy(load_sessions(files, DatasetConfig(task="ball-in-box")), TrainSettings(states=(2, 3), hmm=HMMConfig(n_jobs=1)),
                     folder / "policy.json")
        yield folder, teacher


def test_policy_takes_the_ball_out_from_a_trained_position(trained):
    folder, teacher = trained
    assert all(r["success"] for r in teacher)
    out = folder / "trial.mcap"
    r = run_trial(TrialSpec(ControllerSpec("policy", policy=str(folder / "policy.json")), 4, seed=7,
                            config=ReplayConfig(max_trial_s=4.0), out=str(out)))
    t_teacher = np.median([d["time_s"] for d in teacher])
    assert r["outcome"] == "success" and r["holds"] == 0
    assert 0.5 * t_teacher < r["time_s"] < 2.0 * t_teacher
    # the trial is a session: one demonstration labelled with the outcome, the policy's
    # 50 Hz velocities integrated at 1 kHz (dq_cmd constant over each 20-cycle tick)
    s = SessionReader(out)
    assert s.metadata["replay"]["controller"]["kind"] == "policy"
    (demo,) = s.demos
    assert demo.labels["outcome"] == "success" and demo.labels["time_s"] == r["time_s"]
    q, dq = demo.array("q_cmd"), demo.array("dq_cmd")
    assert np.allclose(np.diff(q, axis=0), dq[1:] * 1e-3, atol=1e-12)
    moving = np.flatnonzero(np.abs(dq).max(axis=1) > 0)
    first = moving[0]
    blocks = dq[first: first + 20 * ((len(moving) - 40) // 20)].reshape(-1, 20, 6)
    assert np.abs(blocks - blocks[:, :1]).max() < 1e-12
    assert r["ticks"] == pytest.approx(r["time_s"] * 50, abs=2)


def test_confidence_hold_when_the_box_is_pushed(trained):
    """A 20 N downward push on the container (no demonstration had one) from 0.2 s: the
    confidence drops, the arm holds after the hold delay, and the trial reports it."""
    folder, _ = trained
    cfg = ReplayConfig(max_trial_s=4.0, hold_after_s=0.3, give_up_s=1.0, push_world_n=(0.0, 0.0, -20.0),
                       push_s=(0.2, 4.0))
    out = folder / "pushed.mcap"
    r = run_trial(TrialSpec(ControllerSpec("policy", policy=str(folder / "policy.json")), 4, seed=7, config=cfg,
                            out=str(out)))
    assert r["outcome"] == "held" and not r["success"] and r["holds"] >= 1
    # 0.3 s of ticks below threshold once the push shows in the filtered wrench (FIR delay
    # 37.5 ms; ticks every 20 ms).  In sensor axes (the ball-in-box default) the push is
    # mostly Fx and Ty, and this small policy reads Tz and Tx, where the push shows through
    # the mount's oscillation: the confidence dips below 1e-3 by 0.3 s but comes back above it
    # twice (0.36-0.40 s and 0.52 s, measured), each time restarting the hold delay; measured
    # first hold 0.82 s
    assert 0.2 + 0.3 - 0.02 <= r["first_hold_s"] <= 0.2 + 0.3 + 0.45
    assert r["duration_s"] == pytest.approx(r["first_hold_s"] + cfg.give_up_s, abs=0.03)
    assert r["min_confidence"] < cfg.confidence_threshold
    (demo,) = SessionReader(out).demos
    t = (demo.t_ns - demo.t_ns[0]) * 1e-9
    q = demo.array("q_cmd")
    held = t > r["first_hold_s"] + 0.002
    assert np.abs(q[held] - q[held][0]).max() == 0.0  # the arm holds its target


def test_confidence_is_the_chi_square_tail_of_the_nearest_state(trained):
    folder, _ = trained
    policy = Policy.load(folder / "policy.json")
    nov = InputNovelty(policy)
    dx = len(policy.input_names)
    s, m = policy.input_scale, policy.input_mean
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = m + s * rng.normal(0.0, 3.0, dx)
        d2 = [mahalanobis(x, policy.means[i, :dx] * s + m,
                          np.linalg.inv(policy.covars[i, :dx, :dx] * np.outer(s, s))) ** 2
              for i in range(policy.n_states)]
        assert np.allclose(nov.distance2(x), d2, rtol=1e-9)
        assert nov(x) == pytest.approx(chi2.sf(min(d2), dx), rel=1e-9)


class _Constant:
    """A controller that always returns ``y`` (what the source must interpolate and clamp)."""

    def __init__(self, y, output, rate_hz=50.0):
        self.y, self.output, self.rate_hz = np.asarray(y, float), output, rate_hz

    def reset(self):
        pass

    def step(self, wrench, q, R):
        return self.y, None


def _source(controller, q0, **kw):
    arm = load_arm()
    src = PolicySource(controller, arm, TeleopConfig(), ReplayConfig(**kw), lambda q: np.eye(3))
    src.new_trial()
    src.reset(q0)
    src.observe(np.zeros(6), q0)
    return src, arm


def test_velocity_commands_are_integrated_and_scaled_as_a_whole_vector():
    q0 = np.array([0.0, -1.5, 0.5, -1.5, 0.0, 0.0])
    src, arm = _source(_Constant([0, 0, 0, 0, 0.1, -0.05], "velocity"), q0)
    steps = np.array([src.step(None, q0).q_target for _ in range(40)])
    assert np.allclose(np.diff(np.vstack([q0, steps]), axis=0), [0, 0, 0, 0, 1e-4, -5e-5], atol=1e-15)
    fast = np.array([0, 0, 0, 0, 30.0, -15.0])  # far above the limits: scaled, direction kept
    src, arm = _source(_Constant(fast, "velocity"), q0)
    cmd = src.step(None, q0)
    bound = TeleopConfig().velocity_limit_fraction * arm.dq_max
    assert np.max(np.abs(cmd.dq_cmd) / bound) == pytest.approx(1.0)
    assert cmd.dq_cmd[4] / cmd.dq_cmd[5] == pytest.approx(-2.0)


def test_workspace_and_joint_limits_clamp_the_target():
    q0 = np.array([0.0, -1.5, 0.5, -1.5, 0.0, 0.0])
    src, _ = _source(_Constant([0, 0, 0, 0, 1.0, 0], "velocity"), q0, workspace_rad=0.05)
    for _ in range(200):
        q = src.step(None, q0).q_target
    assert q[4] == pytest.approx(0.05) and np.allclose(q[[0, 1, 2, 3, 5]], q0[[0, 1, 2, 3, 5]])


def test_target_commands_are_reached_linearly_at_the_next_tick():
    q0 = np.array([0.0, -1.5, 0.5, -1.5, 0.0, 0.0])
    y = q0 + np.array([0, 0, 0, 0, 0, 0.02])
    src, _ = _source(_Constant(y, "target"), q0)
    qs = np.array([src.step(None, q0).q_target for _ in range(20)])
    assert np.allclose(qs[-1], y, atol=1e-15)
    assert np.allclose(qs[:, 5], np.linspace(0.001, 0.02, 20), atol=1e-15)


def _pouring_policy(rng):
    """A pouring-shaped policy: Fz, Fz@start and q in, next joint targets out as increments
    over q, clipped to a range."""
    n, dx, dy = 3, 8, 6
    d = dx + dy
    a = rng.standard_normal((n, d, d))
    q0 = np.array([0.0, -1.5, 0.5, -1.5, 0.0, 0.0])
    return Policy(
        task="pouring", regression="gmra", rate_hz=50.0,
        input_names=["Fz", "Fz@start"] + [f"q{j}" for j in range(1, 7)],
        input_sources=[["wrench_ext", 2], ["wrench_ext@start", 2]] + [["q", j] for j in range(6)],
        output_names=[f"q{j}_next" for j in range(1, 7)], output_signal="q_cmd(t+1)",
        input_mean=np.r_[-5.0, -5.0, q0], input_scale=np.r_[1.0, 1.0, np.full(6, 0.1)],
        output_mean=np.zeros(dy), output_scale=np.full(dy, 0.01),
        startprob=np.full(n, 1 / n), transmat=np.full((n, n), 1 / n),
        means=rng.standard_normal((n, d)) * 0.3, covars=np.array([x @ x.T / d + 0.5 * np.eye(d) for x in a]),
        priors=np.full(n, 1 / n), output_offset=list(range(2, 8)),
        output_range=[(q0 - 0.05).tolist(), (q0 + 0.05).tolist()])


def test_pouring_policy_in_the_loop_sees_the_start_weight_and_its_clamped_targets():
    """PolicyController: the @start input is the first tick's Fz for the policy and for the
    confidence alike; the targets are q plus the learned step, within the policy's range."""
    rng = np.random.default_rng(5)
    p = _pouring_policy(rng)
    ctrl = PolicyController(p)
    nov = InputNovelty(p)
    q0 = np.array([0.0, -1.5, 0.5, -1.5, 0.0, 0.0])
    ctrl.reset()
    w = np.zeros(6)
    seen = []
    for k, fz in enumerate([-7.0, -6.5, -6.0, -5.0]):
        w[2] = fz
        y, conf = ctrl.step(w, q0, np.eye(3))
        x = np.r_[fz, -7.0, q0]  # Fz@start stays the first tick's -7 N
        assert conf == pytest.approx(nov(x), rel=1e-12)
        seen.append(y.copy())
    Y = np.array(seen)
    assert np.all(Y >= q0 - 0.05 - 1e-12) and np.all(Y <= q0 + 0.05 + 1e-12)
    assert np.abs(Y - q0).max() > 1e-4  # it moves
    ctrl.reset()
    w[2] = -3.0
    ctrl.step(w, q0, np.eye(3))
    assert p.inputs_from(wrench_ext=w, q=q0)[1] == -3.0  # a new execution takes its own start


def test_corrupt_policy_file_is_one_clear_line(tmp_path):
    bad = tmp_path / "policy.json"
    bad.write_text('{"format": "forcelfd.policy", "format_version": 1, "checksum": "00"}')
    p = subprocess.run([sys.executable, "-m", "forcelfd", "replay", str(bad), "--trials", "1"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "checksum" in lines[0]


def test_another_tasks_policy_is_one_line_before_anything_runs(tmp_path, trained):
    """A ball-in-box policy with ``--task pouring``: one line naming both tasks, before the
    container is identified (no payload.json, no trial folder) and with no device left open
    (python-can warns on stderr of a bus not shut down)."""
    out = tmp_path / "trials"
    policy = trained[0] / "policy.json"
    p = subprocess.run([sys.executable, "-m", "forcelfd", "replay", str(policy), "--task", "pouring", "--trials", "1",
                        "--out", str(out)], capture_output=True, text=True, timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode != 0 and len(lines) == 1, p.stderr
    assert "is a ball-in-box policy, not pouring" in lines[0] and "--task ball-in-box" in lines[0]
    assert not out.exists()


def test_a_session_file_given_as_the_policy_says_so(tmp_path):
    session = tmp_path / "demos.mcap"
    session.write_bytes(b"\x89MCAP0\r\n" + bytes(64))
    p = subprocess.run([sys.executable, "-m", "forcelfd", "replay", str(session), "--trials", "1", "--no-record"],
                       capture_output=True, text=True, timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode != 0 and len(lines) == 1, p.stderr
    assert "is a session file (MCAP), not a policy" in lines[0] and "forcelfd train" in lines[0]


def test_a_replay_session_that_cannot_build_its_controller_closes_its_devices(trained, caplog):
    """ReplaySession closes the session it built when the controller fails (another task's
    policy given to the library directly): no bus is left for the garbage collector, which
    python-can reports as "not properly shut down"."""
    import gc
    import logging

    from forcelfd.app.replay import ReplaySession
    from forcelfd.errors import PolicyError

    with caplog.at_level(logging.WARNING):
        with pytest.raises(PolicyError, match="not pouring"):
            ReplaySession(ControllerSpec("policy", policy=str(trained[0] / "policy.json")), ReplayConfig(task="pouring"))
        gc.collect()
    assert not [r for r in caplog.records if "not properly shut down" in r.getMessage()]


def test_bad_replay_arguments_are_config_errors():
    with pytest.raises(ConfigError, match="needs a policy file"):
        ControllerSpec("policy")
    with pytest.raises(ConfigError, match="divide 1000"):
        ControllerSpec("hand-coded", rate_hz=30.0)
    with pytest.raises(ConfigError, match="transition floor applies to a policy only"):
        ControllerSpec("teacher", transition_floor=0.01)
    with pytest.raises(ConfigError, match=r"transition_floor must be in \[0, 1\)"):
        ControllerSpec("policy", policy="p.json", transition_floor=-0.1)
    with pytest.raises(ConfigError, match="confidence_threshold"):
        ReplayConfig(confidence_threshold=1.5)
    with pytest.raises(ConfigError, match="push_world_n"):
        ReplayConfig(push_world_n=(1.0, 2.0))


def test_replay_lists_the_failed_starts_for_teleop_starts():
    """--json carries the failed trials' starts; printed, they are a --starts argument that
    parses back to the same points (the corrective-demonstration round trip)."""
    import json

    from forcelfd.commands.replay import starts_argument
    from forcelfd.commands.teleop import parse_starts

    out = subprocess.run([sys.executable, "-m", "forcelfd", "replay", "--controller", "random", "--trials", "2",
                          "--positions", "random", "--max-trial-s", "0.5", "--no-record", "--json", "--seed", "3"],
                         capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    failed = [t["start_xy"] for t in doc["trials"] if not t["success"]]
    assert len(failed) == 2 and doc["failed_starts"] == failed  # the random controller cannot empty it in 0.5 s
    assert np.allclose(parse_starts(starts_argument(failed)), failed, atol=1e-5)


def test_a_set_run_in_parts_has_the_trials_of_the_whole():
    """``--first-trial K``: trials K.. with the starts, seeds and names they have in a longer run."""
    import argparse

    from forcelfd.commands import replay as cmd

    p = argparse.ArgumentParser()
    cmd.add_arguments(p)
    p.add_argument("--seed", type=int, default=3)
    whole = cmd.specs_from_args(p.parse_args(["x.json", "--trials", "7", "--positions", "2,5,9"]))
    part = cmd.specs_from_args(p.parse_args(["x.json", "--trials", "3", "--positions", "2,5,9", "--first-trial", "4"]))
    assert [(s.start, s.seed, s.out, s.labels) for s in part] == [(s.start, s.seed, s.out, s.labels) for s in whole[4:]]


def _still_policy(path):
    """A ball-in-box GMRa policy whose output is zero whatever it reads: block-diagonal
    covariances (no input-output coupling) and zero output means."""
    from forcelfd.policy import Policy

    rng = np.random.default_rng(0)
    n, dx, dy = 2, 2, 6
    covars = np.tile(np.eye(dx + dy), (n, 1, 1))
    means = np.c_[rng.normal(size=(n, dx)), np.zeros((n, dy))]
    Policy("ball-in-box", "gmra", 50.0, ["Tx", "Ty"], [["wrench_base", 3], ["wrench_base", 4]],
           [f"dq{j + 1}" for j in range(dy)], "dq_cmd", np.zeros(dx), np.full(dx, 0.05), np.zeros(dy),
           np.full(dy, 0.05), np.full(n, 1.0 / n), np.full((n, n), 1.0 / n), means, covars,
           np.full(n, 1.0 / n)).save(path)
    return str(path)


def test_the_stall_rule_ends_a_still_trial_and_stall_s_0_never_does(tmp_path, capsys):
    """``forcelfd replay --stall-s``: a policy that never moves the arm ends as stalled once
    the window has passed with nothing moving; with 0 the same trial runs to its time limit;
    a negative window is refused in one line."""
    import json

    from forcelfd.cli import main

    policy = _still_policy(tmp_path / "still.json")
    runs = {}
    for stall in ("1", "0"):
        code = main(["replay", policy, "--trials", "1", "--positions", "4", "--max-trial-s", "2.5",
                     "--stall-s", stall, "--no-record", "--seed", "3", "--json"])
        out, err = capsys.readouterr()
        assert code == 0, err
        doc = json.loads(out)
        (runs[stall],) = doc["trials"]
        assert doc["versions"]["mujoco"] and doc["versions"]["pin"]  # what the trial ran on
    assert runs["1"]["outcome"] == "stalled" and 1.0 <= runs["1"]["duration_s"] < 2.5
    assert runs["0"]["outcome"] == "timeout" and runs["0"]["duration_s"] == 2.5
    assert main(["replay", policy, "--stall-s", "-1", "--no-record"]) != 0
    err = capsys.readouterr().err
    assert "--stall-s" in err and len(err.strip().splitlines()) == 1


def test_replays_stall_window_defaults_to_the_replay_config():
    """``forcelfd replay --stall-s`` defaults to :attr:`ReplayConfig.stall_s` (no second copy of
    the number in the command)."""
    import argparse

    from forcelfd.app.replay import ReplayConfig
    from forcelfd.commands import replay as cmd

    p = argparse.ArgumentParser()
    cmd.add_arguments(p)
    assert p.parse_args([]).stall_s == ReplayConfig.stall_s == ReplayConfig().stall_s


def test_evaluate_passes_its_stall_windows_to_every_trial():
    """``forcelfd evaluate --stall-s`` reaches the ball-in-box trials' configs and
    ``--pouring-stall-s`` the drinks'; by default the ball-in-box trials have no stall rule (the
    paper's scoring) and the drinks the replay's."""
    from forcelfd.app.experiments import EvalConfig, pouring_specs, trial_specs

    cfg = EvalConfig(stall_s=2.0, pouring_stall_s=0.0)
    (spec,) = trial_specs(ControllerSpec("hand-coded"), [4], 1, cfg, None, "positions")
    assert spec.config.stall_s == 2.0 and spec.config.max_trial_s == cfg.eventual_s
    drinks = pouring_specs("p.json", {"interpolated": [300.0]}, 1, cfg, None)
    assert len(drinks) == 2 and all(s.config.stall_s == 0.0 and s.config.task == "pouring" for s in drinks)
    default = EvalConfig()
    assert default.stall_s == 0.0 and default.pouring_stall_s == ReplayConfig().stall_s > 0
    (spec,) = trial_specs(ControllerSpec("hand-coded"), [4], 1, default, None, "positions")
    assert spec.config.stall_s == 0.0
    assert {s.config.stall_s for s in pouring_specs("p.json", {"trained": [400.0]}, 1, default, None)} == {5.0}
    with pytest.raises(ConfigError, match="stall_s"):
        EvalConfig(pouring_stall_s=-1.0)
    with pytest.raises(ConfigError, match="stall_s"):
        EvalConfig(stall_s=-1.0)


def test_a_replay_not_recorded_leaves_no_payload_folder_behind(tmp_path):
    """``--no-record`` identifies the container into a folder of its own; it was left in the
    temporary directory by every run (257 of them on the project's machine)."""
    import os

    env = dict(os.environ, TMPDIR=str(tmp_path))
    p = subprocess.run([sys.executable, "-m", "forcelfd", "replay", "--controller", "hand-coded", "--trials", "1",
                        "--max-trial-s", "0.5", "--no-record", "--json"], capture_output=True, text=True, timeout=180,
                       env=env)
    assert p.returncode == 0, p.stderr
    assert not list(tmp_path.glob("forcelfd-payload-*"))


def test_a_baseline_the_task_lacks_is_refused_before_the_container_is_identified(tmp_path):
    import os

    env = dict(os.environ, TMPDIR=str(tmp_path))
    p = subprocess.run([sys.executable, "-m", "forcelfd", "replay", "--controller", "hand-coded", "--task", "pouring",
                        "--trials", "1", "--no-record"], capture_output=True, text=True, timeout=120, env=env)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "not a baseline of pouring" in lines[0]
    assert not list(tmp_path.glob("forcelfd-payload-*"))  # nothing identified
