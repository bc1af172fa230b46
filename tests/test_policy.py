"""Policy files: round trip, the folded scaling against an explicit one, and bad files."""

import json
import subprocess
import sys

import numpy as np
import pytest

from forcelfd.errors import DataError, PolicyError
from forcelfd.gmr import GMR, GMRa
from forcelfd.policy import FORMAT_VERSION, Policy, _checksum


def _policy(rng, regression="gmra") -> Policy:
    n, dx, dy = 4, 3, 6
    d = dx + dy
    a = rng.standard_normal((n, d, d))
    return Policy(
        task="ball-in-box", regression=regression, rate_hz=50.0,
        input_names=["Tx", "Ty", "Fx"], input_sources=[["wrench_ext", 3], ["wrench_ext", 4], ["wrench_ext", 0]],
        output_names=[f"dq{j + 1}" for j in range(dy)], output_signal="dq_cmd",
        input_mean=np.array([0.1, -0.2, 1.5]), input_scale=np.array([0.05, 0.08, 2.0]),
        output_mean=rng.normal(0, 0.01, dy), output_scale=rng.uniform(0.01, 0.1, dy),
        startprob=rng.dirichlet(np.ones(n)), transmat=rng.dirichlet(np.ones(n), size=n),
        means=rng.standard_normal((n, d)), covars=np.array([x @ x.T / d + 0.2 * np.eye(d) for x in a]),
        priors=rng.dirichlet(np.ones(n)),
        sessions=[{"file": "s.mcap", "sha256": "0" * 64, "demos": 4}], training={"n_demos": 4},
    )


def _inputs(p, rng, t=30):
    return p.input_mean + p.input_scale * rng.standard_normal((t, 3))


@pytest.mark.parametrize("regression", ["gmra", "gmr"])
def test_round_trip_gives_the_same_policy(tmp_path, rng, regression):
    p = _policy(rng, regression)
    q = Policy.load(p.save(tmp_path / "p.json"))
    for name in ("input_mean", "input_scale", "output_mean", "output_scale", "startprob", "transmat", "means",
                 "covars", "priors"):
        assert np.array_equal(getattr(p, name), getattr(q, name)), name
    assert (q.task, q.regression, q.rate_hz, q.input_names, q.input_sources) == \
           (p.task, p.regression, p.rate_hz, p.input_names, p.input_sources)
    X = _inputs(p, rng)
    p.reset(), q.reset()
    assert np.array_equal(np.array([p.step(x) for x in X]), np.array([q.step(x) for x in X]))


@pytest.mark.parametrize("regression", ["gmra", "gmr"])
def test_folded_scaling_equals_scaling_around_the_standardised_model(rng, regression):
    """Conditioning commutes with the affine scaling: standardise x, regress with the model in
    standardised units, unstandardise y; the confidence differs by the log-Jacobian."""
    p = _policy(rng, regression)
    dx = 3
    idx = (np.arange(dx), np.arange(dx, 9))
    ref = GMRa(p.startprob, p.transmat, p.means, p.covars, *idx) if regression == "gmra" \
        else GMR(p.priors, p.means, p.covars, *idx)
    p.reset()
    ref.reset()
    for x in _inputs(p, rng):
        y = p.step(x)
        y_ref = ref.step((x - p.input_mean) / p.input_scale) * p.output_scale + p.output_mean
        assert np.allclose(y, y_ref, rtol=1e-9, atol=1e-12)
        assert p.confidence == pytest.approx(ref.confidence - np.log(p.input_scale).sum(), abs=1e-8)
        assert np.allclose(p.state_weights, ref.weights, atol=1e-10)


def test_inputs_from_loop_signals(rng):
    p = _policy(rng)
    w = np.arange(6.0) + 10
    assert np.array_equal(p.inputs_from(wrench_ext=w, q=np.zeros(6)), [13.0, 14.0, 10.0])
    with pytest.raises(DataError, match="wrench_ext"):
        p.inputs_from(q=np.zeros(6))


def test_base_frame_inputs_are_rotated_as_in_training(rng):
    """A policy trained on ``wrench_base`` gets the same vector from the sensor-frame wrench
    and either the pose's rotation or the joint positions (forward kinematics)."""
    from dataclasses import replace

    from forcelfd.robot import load_arm, sensor_rotations, wrench_in_base

    p = replace(_policy(rng), input_sources=[["wrench_base", 3], ["wrench_base", 4], ["wrench_base", 0]])
    q = np.array([0.2, -1.4, 1.5, -1.7, 0.3, 0.4])
    R = sensor_rotations(load_arm(), q)[0]
    w = rng.normal(size=6)
    expected = wrench_in_base(w, R)[[3, 4, 0]]
    assert np.allclose(p.inputs_from(wrench_ext=w, q=q), expected, atol=1e-12)
    assert np.allclose(p.inputs_from(wrench_ext=w, R_world_sensor=R), expected, atol=1e-12)
    assert np.allclose(p.inputs_from(wrench_base=wrench_in_base(w, R)), expected, atol=1e-12)
    assert not np.allclose(expected, w[[3, 4, 0]])  # the rotation is not the identity here
    with pytest.raises(DataError, match="R_world_sensor or q"):
        p.inputs_from(wrench_ext=w)


def _rewrite(path, edit):
    doc = json.loads(path.read_text())
    edit(doc)
    doc["checksum"] = _checksum({k: v for k, v in doc.items() if k != "checksum"})
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize("damage, message", [
    (lambda p: p.write_text(p.read_text()[: len(p.read_text()) // 2]), "not valid JSON"),
    (lambda p: p.write_text(p.read_text().replace('"rate_hz": 50.0', '"rate_hz": 51.0')), "checksum mismatch"),
    (lambda p: p.write_text("[1, 2, 3]"), "not a forcelfd policy"),
    (lambda p: p.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00"), "not a policy file \\(not text\\)"),
    (lambda p: _rewrite(p, lambda d: d.update(format_version=FORMAT_VERSION + 1)), "newer .* upgrade forcelfd"),
    (lambda p: _rewrite(p, lambda d: d["hmm"]["means"].pop()), r"hmm.means' has shape \(3, 9\), expected \(4, 9\)"),
    (lambda p: _rewrite(p, lambda d: d["hmm"].pop("transmat")), "hmm.transmat' is missing"),
    (lambda p: _rewrite(p, lambda d: d.update(regression="lstm")), "unknown regression 'lstm'"),
    (lambda p: _rewrite(p, lambda d: d["hmm"].pop("transition_floor")), "hmm.transition_floor' is missing"),
    (lambda p: _rewrite(p, lambda d: d["hmm"].update(transition_floor=1.5)), r"transition_floor must be in \[0, 1\)"),
    (lambda p: _rewrite(p, lambda d: d["hmm"]["covars"][0][0].__setitem__(0, -5.0)), "state 0 has a variance of -5"),
    (lambda p: _rewrite(p, lambda d: d["hmm"]["transmat"][0].__setitem__(0, 3.0)), "unusable.*sum to 1"),
    (lambda p: _rewrite(p, lambda d: d["inputs"]["sources"][0].__setitem__(0, "joystick")), "sources"),
    (lambda p: _rewrite(p, lambda d: d["inputs"]["scale"].__setitem__(0, 0.0)), "scales must be positive"),
])
def test_bad_files_give_one_clear_policy_error(tmp_path, rng, damage, message):
    path = _policy(rng).save(tmp_path / "p.json")
    damage(path)
    one_policy_error(path, message)


def one_policy_error(path, message) -> None:
    """Loading ``path`` is one PolicyError line naming the file and matching ``message``."""
    with pytest.raises(PolicyError, match=message) as info:
        Policy.load(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def _pouring_policy(rng) -> Policy:
    """Two wrench inputs and the six joint positions in; the six next targets out, learned as
    increments over the joint positions (inputs 2..7)."""
    from dataclasses import replace

    n, dx, dy = 3, 8, 6
    d = dx + dy
    a = rng.standard_normal((n, d, d))
    base = _policy(rng)
    return replace(
        base, task="pouring", input_names=["Tx", "Fz"] + [f"q{j}" for j in range(1, 7)],
        input_sources=[["wrench_base", 3], ["wrench_base", 2]] + [["q", j] for j in range(6)],
        output_names=[f"q{j}_next" for j in range(1, 7)], output_signal="q_cmd(t+1)",
        input_mean=np.r_[0.1, -3.0, rng.uniform(-2, 2, 6)], input_scale=np.r_[0.05, 0.5, rng.uniform(0.1, 1, 6)],
        output_mean=rng.normal(0, 1e-3, dy), output_scale=rng.uniform(1e-3, 1e-2, dy),
        startprob=rng.dirichlet(np.ones(n)), transmat=rng.dirichlet(np.ones(n), size=n),
        means=rng.standard_normal((n, d)), covars=np.array([x @ x.T / d + 0.2 * np.eye(d) for x in a]),
        priors=rng.dirichlet(np.ones(n)), output_offset=list(range(2, 8)))


def test_offset_round_trip_and_the_output_is_the_increment_plus_the_input(tmp_path, rng):
    p = _pouring_policy(rng)
    path = p.save(tmp_path / "p.json")
    doc = json.loads(path.read_text())
    assert doc["format_version"] == 3 and doc["outputs"]["offset"] == [2, 3, 4, 5, 6, 7]  # GMRa files stay format 3
    q = Policy.load(path)
    assert q.output_offset == [2, 3, 4, 5, 6, 7]
    from dataclasses import replace

    increments = replace(p, output_offset=None)  # the same model, predicting the increment alone
    X = p.input_mean + p.input_scale * rng.standard_normal((40, 8))
    q.reset(), increments.reset()
    for x in X:
        y, dy = q.step(x).copy(), increments.step(x).copy()
        assert np.allclose(y, dy + x[2:8], rtol=0, atol=1e-12)
        assert np.abs(y - x[2:8]).max() < 0.2  # a small step from where the arm is
    # a policy with no offset saves null and loads as None
    plain = Policy.load(_policy(rng).save(tmp_path / "plain.json"))
    assert plain.output_offset is None and json.loads((tmp_path / "plain.json").read_text())["outputs"]["offset"] is None


def test_start_inputs_keep_the_first_value_after_reset(tmp_path, rng):
    """``wrench_ext@start``: the wrench as it was at the first tick of the execution (how full
    the bottle was), the same through the execution, taken afresh after reset()."""
    from dataclasses import replace

    p = replace(_pouring_policy(rng), input_names=["Tx", "Fz@start"] + [f"q{j}" for j in range(1, 7)],
                input_sources=[["wrench_ext", 3], ["wrench_ext@start", 2]] + [["q", j] for j in range(6)])
    p = Policy.load(p.save(tmp_path / "p.json"))
    assert p.input_sources[1] == ["wrench_ext@start", 2]
    q = np.linspace(-1, 1, 6)
    w = [np.arange(6.0) + 10 * k for k in range(3)]
    p.reset()
    x0, x1 = p.inputs_from(wrench_ext=w[0], q=q), p.inputs_from(wrench_ext=w[1], q=q)
    assert x0[0] == 3.0 and x1[0] == 13.0  # the live torque
    assert x0[1] == x1[1] == 2.0  # Fz at the start
    assert np.array_equal(x1[2:], q)
    p.reset()
    assert p.inputs_from(wrench_ext=w[2], q=q)[1] == 22.0


def test_output_range_clips_every_output(tmp_path, rng):
    from dataclasses import replace

    free = _pouring_policy(rng)
    X = free.input_mean + free.input_scale * rng.standard_normal((60, 8))
    free.reset()
    Y = np.array([free.step(x).copy() for x in X])
    lo, hi = np.quantile(Y, 0.2, axis=0), np.quantile(Y, 0.8, axis=0)
    clamped = Policy.load(replace(free, output_range=[lo.tolist(), hi.tolist()]).save(tmp_path / "p.json"))
    assert np.allclose(clamped.output_range, [lo, hi], rtol=0, atol=0)
    clamped.reset()
    Yc = np.array([clamped.step(x).copy() for x in X])
    assert np.array_equal(Yc, np.clip(Y, lo, hi))
    assert 0.3 < np.mean(Yc != Y) < 0.5  # about 40 % of the values were outside the 20-80 % band
    with pytest.raises(PolicyError, match="output_range must be"):
        replace(free, output_range=[hi.tolist(), lo.tolist()])


def test_format_1_files_still_load(tmp_path, rng):
    """Format 1 had no outputs.offset: every model predicted its outputs directly."""
    p = _policy(rng)
    path = p.save(tmp_path / "p.json")
    _rewrite(path, lambda d: (d.update(format_version=1), d["outputs"].pop("offset")))
    old = Policy.load(path)
    assert old.output_offset is None
    X = _inputs(p, rng)
    p.reset(), old.reset()
    assert np.array_equal(np.array([p.step(x) for x in X]), np.array([old.step(x) for x in X]))
    # a format-1 file that somehow carries an offset: ignored, as format 1 never read one
    _rewrite(path, lambda d: d["outputs"].update(offset=[0, 1, 2, 0, 1, 2]))
    assert Policy.load(path).output_offset is None


def test_transition_floor_round_trips_and_format_2_files_run_as_fitted(tmp_path, rng):
    """Format 3 stores hmm.transition_floor; a format-2 file (none stored) runs on the HMM's
    transitions as fitted, as it did."""
    from dataclasses import replace

    p = replace(_policy(rng), transition_floor=0.01)
    path = p.save(tmp_path / "p.json")
    q = Policy.load(path)
    assert json.loads(path.read_text())["hmm"]["transition_floor"] == 0.01 == q.transition_floor
    X = _inputs(p, rng)
    p.reset(), q.reset()
    assert np.array_equal(np.array([p.step(x) for x in X]), np.array([q.step(x) for x in X]))
    _rewrite(path, lambda d: (d.update(format_version=2), d["hmm"].pop("transition_floor")))
    old, fitted = Policy.load(path), replace(p, transition_floor=0.0)
    assert old.transition_floor == 0.0
    old.reset(), fitted.reset()
    y_old, y_fit = np.array([old.step(x) for x in X]), np.array([fitted.step(x) for x in X])
    assert np.array_equal(y_old, y_fit)
    p.reset()
    assert not np.allclose(y_fit, np.array([p.step(x) for x in X]), rtol=0, atol=1e-9)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["outputs"].pop("offset"), "outputs.offset' is missing"),
    (lambda d: d["outputs"].update(offset=[2, 3, 4, 5, 6]), "outputs.offset' must be null or"),
    (lambda d: d["outputs"].update(offset=[2, 3, 4, 5, 6, 8]), r"outputs.offset' must be null or .*0\.\.7"),
    (lambda d: d["outputs"].update(offset=[2, 3, 4, 5, 6, True]), "outputs.offset' must be null or"),
    (lambda d: d["outputs"].update(offset="q"), "outputs.offset' must be null or"),
    (lambda d: d["outputs"].update(range=[[0.0] * 6]), "outputs.range' must be null or"),
    (lambda d: d["outputs"].update(range=[[0.0] * 6, [1.0] * 5 + [True]]), "outputs.range' must be null or"),
])
def test_bad_offset_is_one_policy_error(tmp_path, rng, edit, message):
    path = _pouring_policy(rng).save(tmp_path / "p.json")
    _rewrite(path, edit)
    one_policy_error(path, message)


def test_missing_file(tmp_path):
    with pytest.raises(PolicyError, match="cannot read policy file"):
        Policy.load(tmp_path / "nope.json")


def test_a_session_file_or_binary_is_named_for_what_it_is(tmp_path, rng):
    mcap = tmp_path / "demos.mcap"
    mcap.write_bytes(b"\x89MCAP0\r\n" + bytes(32))
    with pytest.raises(PolicyError, match=r"is a session file \(MCAP\), not a policy; train one"):
        Policy.load(mcap)
    blob = tmp_path / "p.json"
    blob.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(PolicyError, match=r"is not a policy file \(not text\)"):
        Policy.load(blob)


def test_load_for_a_task_refuses_another_tasks_policy(tmp_path, rng):
    path = _policy(rng).save(tmp_path / "p.json")
    assert Policy.load(path, task="ball-in-box").task == "ball-in-box"
    with pytest.raises(PolicyError, match="is a ball-in-box policy, not pouring; pass --task ball-in-box"):
        Policy.load(path, task="pouring")


def test_loading_imports_no_learning_stack(tmp_path, rng):
    path = _policy(rng).save(tmp_path / "p.json")
    code = ("import sys, numpy as np; from forcelfd.policy import Policy; p = Policy.load(sys.argv[1]); "
            "p.reset(); p.step(np.zeros(3)); "
            "print(','.join(m for m in ('hmmlearn', 'sklearn', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
