"""``forcelfd train`` end to end: session files written here, the real CLI, policy and report."""

import hashlib
import json

import numpy as np
import pytest

from forcelfd import cli
from forcelfd.bench.learn import synthetic_ball_in_box
from forcelfd.commands.train import parse_states
from forcelfd.errors import ConfigError
from forcelfd.policy import Policy
from forcelfd.session import SessionWriter, new_record


def _write_session(path, demos):
    w = SessionWriter(path, block=True)
    t_offset = 0
    for idx, (t_ns, sig, labels) in enumerate(demos):
        recs = new_record(len(t_ns))
        recs["t_ns"] = t_ns + t_offset
        recs["demo"] = idx
        for name in ("wrench_ext", "dq_cmd", "q", "q_cmd"):
            recs[name] = sig[name]
        w.event("demo_start", t_ns=int(recs["t_ns"][0]), demo=idx, task=labels["task"],
                initial_position=labels["initial_position"])
        for r in recs:
            w.put(r)
        w.event("demo_end", t_ns=int(recs["t_ns"][-1]), demo=idx, success=True,
                duration_s=(int(recs["t_ns"][-1]) - int(recs["t_ns"][0])) * 1e-9)
        t_offset = int(recs["t_ns"][-1]) + 1_000_000_000
    w.close()
    return path


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sessions")
    demos = synthetic_ball_in_box(seed=3, n_demos=8, speed=1.0)
    return [_write_session(folder / "a.mcap", demos[:4]), _write_session(folder / "b.mcap", demos[4:])]


def _train(capsys, *args):
    code = cli.main(["train", *map(str, args), "--json"])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def trained(sessions, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "policy.json"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = cli.main(["train", *map(str, sessions), "--task", "ball-in-box", "--out", str(out),
                         "--states", "2-4", "--k", "4", "--restarts", "1", "--jobs", "1", "--seed", "5",
                         "--wrench-frame", "sensor", "--json"])
    return code, json.loads(buf.getvalue()), out


def test_train_writes_a_policy_that_learned_the_task(trained, sessions):
    code, summary, out = trained
    assert code == 0
    p = Policy.load(out)
    assert p.task == "ball-in-box" and p.regression == "gmra" and p.rate_hz == 50.0
    # the ball's position is in the torques: MIFS-U must take T_x and T_y first
    assert set(summary["selected"][:2]) == {"Tx", "Ty"} and p.input_names == summary["selected"]
    # the synthetic demonstrations are measured in sensor axes (--wrench-frame sensor; the
    # default, the paper's base axes, is tests/test_dataset.py's)
    assert [s for s, _ in p.input_sources] == ["wrench_ext"] * len(p.input_names)
    assert p.training["dataset"]["wrench_frame"] == "sensor"
    assert summary["states"] == [2, 3, 4] and p.n_states == summary["best_states"]
    # the summary says when BIC's choice is the top of the sweep (the sweep may be too narrow)
    assert summary["bic_at_edge"] == (summary["best_states"] == 4)
    assert [s["sha256"] for s in p.sessions] == [hashlib.sha256(f.read_bytes()).hexdigest() for f in sessions]
    assert p.versions["hmmlearn"] and p.versions["numpy"]
    # replayed on its own demonstrations, GMRa explains most of the tilt commands (joints 5, 6;
    # measured 0.57 and 0.61 of their spread with tick-mean targets in sensor axes, 0.74 and
    # 0.63 in base axes; joints 1-4 are the teacher's random jitter)
    stds = np.array(p.output_scale)
    rmse = np.array([summary["fit_rmse"]["gmra"][n] for n in p.output_names])
    assert np.all(rmse[4:] < 0.7 * stds[4:])


def test_train_writes_the_report(trained):
    _, summary, out = trained
    folder = out.with_name("policy_report")
    assert summary["report"] == str(folder / "report.md")
    for name in ("mi", "mifs", "bic", "states", "reproduction"):
        data = (folder / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    md = (folder / "report.md").read_text()
    assert f"**{', '.join(summary['selected'])}**" in md
    assert all(f"| {n} |" in md for n in (2, 3, 4))  # a BIC table row per state count
    assert f"**{summary['best_states']} states**" in md


def test_same_seed_same_policy_bytes(trained, sessions, tmp_path, capsys):
    _, _, out = trained
    again = tmp_path / "again.json"
    code, _, _ = _train(capsys, *sessions, "--out", again, "--states", "2-4", "--k", "4", "--restarts", "1",
                        "--jobs", "1", "--seed", "5", "--wrench-frame", "sensor", "--no-report")
    assert code == 0 and again.read_bytes() == out.read_bytes()


def test_phi_rule_and_gmr(sessions, tmp_path, capsys):
    code, out, _ = _train(capsys, *sessions, "--out", tmp_path / "k.json", "--phi", "0.3", "--states", "3",
                          "--restarts", "1", "--jobs", "1", "--regression", "gmr", "--no-report")
    summary = json.loads(out)
    assert code == 0 and summary["report"] is None
    taken, stop = summary["zeta"][:-1], summary["zeta"][-1]
    assert len(taken) == len(summary["selected"]) - 1 and all(z >= 0.3 for z in taken) and stop < 0.3
    assert Policy.load(tmp_path / "k.json").regression == "gmr"


def test_wrench_frame_option_reads_the_base_frame_wrench(trained, sessions, tmp_path, capsys):
    code, out, _ = _train(capsys, *sessions, "--out", tmp_path / "b.json", "--k", "2", "--states", "3",
                          "--restarts", "1", "--jobs", "1", "--wrench-frame", "base", "--velocity-target", "instant",
                          "--no-report")
    assert code == 0, out
    p = Policy.load(tmp_path / "b.json")
    assert [s for s, _ in p.input_sources] == ["wrench_base", "wrench_base"]
    assert p.training["dataset"]["wrench_frame"] == "base" and p.training["dataset"]["velocity_target"] == "instant"
    # instant targets keep each demonstration's last tick, which tick-mean ones drop
    assert json.loads(out)["samples"] == trained[1]["samples"] + 8


def test_ball_in_box_joint_inputs_read_those_joints(trained, sessions, tmp_path, capsys):
    """``--joint-inputs 5,6``: the measured q5 and q6 are inputs after the wrench, read by the
    policy from the loop's q (joint indices 4 and 5), scaled no smaller than --joint-scale."""
    code, out, _ = _train(capsys, *sessions, "--out", tmp_path / "j.json", "--k", "2", "--states", "3",
                          "--restarts", "1", "--jobs", "1", "--joint-inputs", "5,6", "--joint-scale", "0.01",
                          "--wrench-frame", "sensor", "--no-report")
    assert code == 0, out
    p = Policy.load(tmp_path / "j.json")
    assert p.input_names[-2:] == ["q5", "q6"] and p.input_sources[-2:] == [["q", 4], ["q", 5]]
    assert [s for s, _ in p.input_sources[:2]] == ["wrench_ext", "wrench_ext"]
    assert p.training["dataset"]["joint_inputs"] == [5, 6]
    q = np.arange(6) / 100.0
    x = p.inputs_from(wrench_ext=np.arange(6.0), q=q)
    assert x[-2:].tolist() == [0.04, 0.05] and len(x) == 4


def test_pouring_takes_q_as_input_and_predicts_the_next_command(tmp_path, capsys):
    demos = synthetic_ball_in_box(seed=4, n_demos=3, speed=1.0)
    for _, _, labels in demos:
        labels["task"] = "pouring"  # same signals; only the task's input/output split differs
    path = _write_session(tmp_path / "pour.mcap", demos)
    code, out, _ = _train(capsys, path, "--task", "pouring", "--out", tmp_path / "pour.json", "--k", "2",
                          "--states", "3", "--restarts", "1", "--jobs", "1", "--no-report")
    assert code == 0, out
    p = Policy.load(tmp_path / "pour.json")
    # the selected wrench, Fz as it was at the start, then q(t)
    assert p.input_names[2] == "Fz@start" and p.input_sources[2] == ["wrench_base@start", 2]
    assert p.input_names[3:] == [f"q{j}" for j in range(1, 7)] and p.input_sources[3:] == [["q", j] for j in range(6)]
    assert p.output_names == [f"q{j}_next" for j in range(1, 7)] and p.output_signal == "q_cmd(t+1)"
    # the model learned the increment q_cmd(t+1) - q(t) and adds q(t) back
    assert p.output_offset == [3, 4, 5, 6, 7, 8]
    assert p.training["dataset"]["next_target"] == "increment" and p.training["settings"]["joint_scale_rad"] == 0.1
    # the joint targets are clipped to the range the teacher commanded
    from forcelfd.dataset import DatasetConfig, load_sessions

    Y = load_sessions(path, DatasetConfig(task="pouring")).outputs()
    assert np.allclose(p.output_range, [Y.min(axis=0), Y.max(axis=0)], rtol=0, atol=0)
    # the increments' scale is the motion per 20 ms tick, not the joints' range
    assert np.all(np.array(p.output_scale) < 0.01)
    # replayed on its own demonstrations (inputs from the recording), the policy tracks the
    # next command to a small fraction of the tilt (joints 5 and 6 tilt the box by ~0.04 rad)
    rmse = json.loads(out)["fit_rmse"]["gmra"]
    assert max(rmse.values()) < 0.002
    # --parametric: every state has the same Fz@start marginal (the data's), and the policy
    # file is otherwise the same kind (the states' regressions move with Fz@start)
    code, out, _ = _train(capsys, path, "--task", "pouring", "--out", tmp_path / "par.json", "--k", "2",
                          "--states", "3", "--restarts", "1", "--jobs", "1", "--no-report", "--parametric")
    assert code == 0, out
    pp = Policy.load(tmp_path / "par.json")
    assert pp.input_names == p.input_names and pp.training["settings"]["parametric"] is True
    means, covars = np.array(pp.means), np.array(pp.covars)
    assert np.allclose(means[:, 2], means[0, 2], atol=1e-12) and abs(means[0, 2]) < 1e-9  # standardised: mean 0
    assert np.allclose(covars[:, 2, 2], covars[0, 2, 2], atol=1e-12) and covars[0, 2, 2] == pytest.approx(1, rel=0.01)
    assert max(json.loads(out)["fit_rmse"]["gmra"].values()) < 0.002


def test_pouring_absolute_targets_are_still_available(tmp_path, capsys):
    demos = synthetic_ball_in_box(seed=4, n_demos=3, speed=1.0)
    for _, _, labels in demos:
        labels["task"] = "pouring"
    path = _write_session(tmp_path / "pour.mcap", demos)
    code, out, _ = _train(capsys, path, "--task", "pouring", "--out", tmp_path / "abs.json", "--k", "2",
                          "--states", "3", "--restarts", "1", "--jobs", "1", "--no-report", "--target", "absolute",
                          "--start-inputs", "none", "--no-clamp")
    assert code == 0, out
    p = Policy.load(tmp_path / "abs.json")
    assert p.output_offset is None and p.output_range is None and p.input_names[2:] == [f"q{j}" for j in range(1, 7)]
    assert np.all(np.array(p.output_scale[4:]) > 0.005)  # the joints' range: the identity of q(t)


@pytest.mark.parametrize("args, message", [
    (["missing.mcap"], "session file missing.mcap does not exist"),
    (["{s}", "--states", "ten"], "--states takes a range"),
    (["{s}", "--k", "0"], "k must be a positive integer"),
    (["{s}", "--phi", "2"], r"phi must be in \(0, 1\]"),
    (["{s}", "--rate-hz", "0"], r"rate_hz must be in \(0, 1000\]"),
    (["{s}", "--task", "pouring"], "no usable pouring demonstrations"),
    (["{s}", "--action-lag", "-0.1"], r"action_lag_s must be in \[0, 2\] s"),
    (["{s}", "--parametric"], "a parametric HMM needs @start inputs"),
    (["{s}", "--joint-inputs", "5,x"], "--joint-inputs takes joint numbers 1-6"),
    (["{s}", "--joint-inputs", "7"], "joint_inputs must be distinct joint numbers 1-6"),
    (["{s}", "--joint-inputs", "5,5"], "joint_inputs must be distinct joint numbers 1-6"),
    (["{s}", "--task", "pouring", "--joint-inputs", "5"], "joint_inputs is for joint-velocity tasks"),
    (["{s}", "--target", "absolute"], "--target is for tasks that learn joint targets; ball-in-box does not"),
    (["{s}", "--no-clamp"], "--no-clamp is for tasks that learn joint targets"),
    (["{s}", "--start-inputs", "none"], "--start-inputs is for tasks that learn joint targets"),
    (["{s}", "--task", "pouring", "--velocity-target", "instant"],
     "--velocity-target is for tasks that learn joint velocities; pouring does not"),
])
def test_bad_arguments_end_in_one_line(sessions, tmp_path, capsys, args, message):
    args = [a.replace("{s}", str(sessions[0])) for a in args]
    code, out, err = _train(capsys, *args, "--out", tmp_path / "x.json")
    assert code != 0 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("forcelfd train: error: ")
    import re

    assert re.search(message, lines[0]), lines[0]


def test_a_session_cut_before_any_demonstration_is_one_warning_and_one_error(sessions, tmp_path, capsys):
    """A recording killed before its first chunk closed: the reader's warning as one line of the
    command's (not Python's two, with the source line), then the error saying why."""
    from cuts import cut_before_first_record

    cut = cut_before_first_record(sessions[0], tmp_path / "cut.mcap")
    code, out, err = _train(capsys, cut, "--out", tmp_path / "x.json")
    lines = err.strip().splitlines()
    assert code != 0 and out == "" and len(lines) == 2, err
    assert lines[0].startswith("forcelfd train: warning: ") and "truncated" in lines[0]
    assert lines[1].startswith("forcelfd train: error: no usable") and "cut.mcap: no demonstration" in lines[1]
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize("command", ["train", "replay", "evaluate", "explore", "demo"])
def test_jobs_is_parsed_as_a_positive_integer(command, capsys):
    """``--jobs 0`` is argparse's one line naming the option (it was a ConfigError naming n_jobs,
    and only once the command ran)."""
    argv = [command] + (["x.mcap"] if command in ("train", "replay", "explore") else []) + ["--jobs", "0"]
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and len(err) == 1 and "argument --jobs: must be a positive integer, got '0'" in err[0]


def test_inspect_tells_what_a_policy_holds(trained, sessions, capsys):
    """``forcelfd inspect POLICY.json``: the model as train chose it and the sessions it came
    from by their SHA-256, read back from the file (not from train's own output)."""
    from forcelfd.dataset import file_sha256

    code, summary, out = trained
    capsys.readouterr()
    assert cli.main(["inspect", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    p = Policy.load(out)
    assert info["task"] == "ball-in-box" and [i["name"] for i in info["inputs"]] == summary["selected"]
    assert info["states"] == p.means.shape[0] == summary["best_states"] == info["state_choice"]["chose"]
    assert info["state_choice"]["swept"] == [2, 3, 4] and info["mifs"]["selected"] == summary["selected"]
    assert {s["file"]: s["sha256"] for s in info["sessions"]} == {f.name: file_sha256(f) for f in sessions}
    assert info["demos"] == summary["demos"] and info["samples"] == summary["samples"]
    # the runner-up: the sweep's second lowest BIC-ESS and its margin, as train printed it
    ess = dict(zip(summary["states"], summary["bic_ess"]))
    ranked = sorted(ess, key=ess.get)
    assert ranked[0] == summary["best_states"] and info["state_choice"]["runner_up"] == summary["runner_up"]
    assert summary["runner_up"]["states"] == ranked[1]
    assert summary["runner_up"]["margin"] == pytest.approx(ess[ranked[1]] - ess[ranked[0]], abs=0.02)
    assert cli.main(["inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert "a ball-in-box policy, gmra at 50 Hz" in text and f"{info['states']} states" in text


def test_inspect_states_are_the_models_own_in_their_units(trained, sessions, capsys):
    """``forcelfd inspect POLICY.json --states``: each state's means undo the policy's
    standardisation (the GMRa means it regresses with), its stay and exits are the transition
    matrix's row; a session with ``--states`` is refused in one line."""
    _, _, out = trained
    capsys.readouterr()
    assert cli.main(["inspect", str(out), "--json"]) == 0
    states = json.loads(capsys.readouterr().out)["hmm_states"]
    p = Policy.load(out)
    dx = len(p.input_names)
    unscaled = p.means * np.r_[p.input_scale, p.output_scale] + np.r_[p.input_mean, p.output_mean]
    assert len(states) == p.means.shape[0]
    for k, st in enumerate(states):
        np.testing.assert_allclose(list(st["inputs"].values()), unscaled[k, :dx], rtol=1e-12)
        np.testing.assert_allclose(list(st["outputs"].values()), unscaled[k, dx:], rtol=1e-12)
        assert st["stay"] == pytest.approx(p.transmat[k, k])
        row = {str(j): v for j, v in enumerate(p.transmat[k]) if j != k and v >= 1e-3}
        assert st["exits"] == pytest.approx(row)
    assert cli.main(["inspect", str(out), "--states"]) == 0
    text = capsys.readouterr().out
    assert sum(line.startswith(f"    {k}: stay ") for line in text.splitlines() for k in range(len(states))) == len(states)
    assert cli.main(["inspect", str(sessions[0]), "--states"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--states is for a policy file" in err[0]


def test_inspect_states_name_a_pouring_policys_increments():
    """A policy with an output offset learns increments over its inputs: its states' outputs
    are named ``q1_step`` .., not the ``q1_next`` targets the policy returns."""
    from test_hooks import toy_policy

    from forcelfd.commands.inspect import state_table

    p = toy_policy("pouring")
    states = state_table(p)
    assert list(states[0]["outputs"]) == [f"q{j}_step" for j in range(1, 7)]
    np.testing.assert_allclose(list(states[1]["outputs"].values()),
                               p.means[1, len(p.input_names):] * p.output_scale + p.output_mean, rtol=1e-12)


def test_parse_states():
    assert parse_states("2-10") == tuple(range(2, 11))
    assert parse_states("5,3,3") == (3, 5)
    with pytest.raises(ConfigError):
        parse_states("0-3")
