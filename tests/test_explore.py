"""SAIL's perturbations (forcelfd.explore) against Pinocchio, and forcelfd explore end to end."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from forcelfd.explore import (Perturbation, action_distance, draw_perturbation, joint_trajectory, keyframe_indices,
                              perturbed_keyframes, sensor_poses, solve_ik, top_fraction, value_scores)
from forcelfd.robot import load_arm

HOME = np.array([math.pi / 2, -math.pi / 2, math.pi / 2, 0.0, math.pi / 2, -math.pi / 2])


@pytest.fixture(scope="module")
def arm():
    return load_arm()


def test_value_score_is_eq_3_and_the_top_quarter():
    d_a = np.array([1.0, 2.0, 4.0, 0.0])
    d_e = np.array([0.5, 0.0, 1.0, 0.25])
    psi = value_scores(d_a, d_e, 0.3)
    assert np.allclose(psi, 0.3 * d_a / 4 + 0.7 * (1 - d_e / 1.0))
    assert top_fraction(psi, 0.25).tolist() == [False, True, False, False]
    assert top_fraction(np.arange(100.0), 0.25).sum() == 25 and top_fraction(np.arange(100.0))[-25:].all()


def test_ik_reaches_a_pose_pinocchio_computed(arm):
    rng = np.random.default_rng(3)
    for _ in range(5):
        q_true = HOME + rng.uniform(-0.2, 0.2, 6)
        R, p = sensor_poses(arm, q_true[None])
        q, res = solve_ik(arm, HOME, R[0], p[0])
        R1, p1 = sensor_poses(arm, q[None])
        assert res < 1e-6 and np.allclose(p1, p, atol=1e-6) and np.allclose(R1, R, atol=1e-6)


def test_action_distance_is_eq_1(arm):
    Q = np.array([HOME, HOME + 0.05])
    R, p = sensor_poses(arm, Q)
    moved = Perturbation((1,), (0,), ("translation",), (0.03,))
    Q1, res = perturbed_keyframes(arm, Q, moved)
    _, p1 = sensor_poses(arm, Q1)
    assert res < 1e-6 and np.allclose(p1[1] - p[1], [0.03, 0, 0], atol=1e-6)
    assert action_distance(arm, Q, Q1) == pytest.approx(0.03**2, abs=1e-9)
    turned = Perturbation((1,), (2,), ("rotation",), (-0.2,))
    Q2, _ = perturbed_keyframes(arm, Q, turned)
    R2, p2 = sensor_poses(arm, Q2)
    assert np.allclose(p2[1], p[1], atol=1e-6)  # about the sensor origin
    assert action_distance(arm, Q, Q2) == pytest.approx(0.2 / 4, abs=1e-6)


def test_perturbations_are_drawn_as_sail_does():
    rng = np.random.default_rng(0)
    counts = set()
    for _ in range(300):
        p = draw_perturbation(rng, 5, 0.1, 0.02)
        counts.add(len(p.keyframes))
        assert 0 not in p.keyframes and len(set(p.keyframes)) == len(p.keyframes) <= 4
        for kd, v in zip(p.kinds, p.amounts):
            assert abs(v) <= (0.1 if kd == "rotation" else 0.02)
    assert counts == {1, 2, 3, 4}
    assert keyframe_indices(101, 5).tolist() == [0, 25, 50, 75, 100]
    traj = joint_trajectory(np.array([[0.0], [1.0]]), np.array([0.0, 1.0]), 0.25, hold_s=0.5)
    assert traj[:, 0].tolist() == [0.0, 0.25, 0.5, 0.75, 1.0, 1.0, 1.0]


def test_explore_command_end_to_end(tmp_path, capsys):
    """One teacher demonstration, four perturbations: simulated, ranked, the kept one and the
    original executed in the 1 kHz loop and recorded with their truth."""
    from forcelfd.app.teach import TeachConfig, TeachSession
    from forcelfd.cli import main

    demo = tmp_path / "demo.mcap"
    with TeachSession(TeachConfig(seed=2), out=demo) as s:
        s.record(1)
        s.identified.save(tmp_path / "payload.json")  # one identification for the demonstration and the executions
    code = main(["explore", str(demo), "--perturbations", "4", "--out", str(tmp_path / "ex"), "--json",
                 "--payload", str(tmp_path / "payload.json")])
    out, err = capsys.readouterr()
    assert code == 0, err
    doc = json.loads(out)
    assert doc["perturbations"] == 4 and doc["kept"] == 1 and doc["executions"] == 2
    assert doc["original"]["success"] is True
    full = json.loads((tmp_path / "ex" / "results.json").read_text())
    psi = [p["psi"] for p in full["perturbations"]]
    assert [p["top"] for p in full["perturbations"]] == [v == max(psi) for v in psi]
    assert (tmp_path / "ex" / "fig4.png").exists()
    from forcelfd.session import SessionReader

    ex = {e["perturbation_index"]: e for e in full["executions"]}
    for e in ex.values():
        labels = SessionReader(e["session"]).demos[0].labels
        assert labels["success"] == e["success"] and labels["controller"] == (
            "original" if e["perturbation_index"] < 0 else f"perturbation-{e['perturbation_index']}")
    assert main(["explore", str(demo), "--out", str(tmp_path / "ex")]) != 0
    assert "--overwrite" in capsys.readouterr().err
    assert main(["explore", str(demo), "--demo", "7", "--out", str(tmp_path / "ex7")]) != 0
    assert "no complete demonstration 7" in capsys.readouterr().err
    assert not (tmp_path / "ex7").exists()  # a demonstration that is not there leaves no folder behind

    # the executions are training sessions: the demonstration plus every successful one, the
    # failed ones left out by train's default, each file named in the policy's provenance
    code = main(["train", str(demo), str(tmp_path / "ex" / "executions"), "--out", str(tmp_path / "p.json"),
                 "--states", "2", "--restarts", "1", "--jobs", "1", "--no-report", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    trained = json.loads(out)
    ok = sum(bool(e["success"]) for e in ex.values())
    assert trained["demos"] == 1 + ok
    assert sum("labelled success: false" in s for s in trained["skipped"]) == len(ex) - ok
    from forcelfd.policy import Policy

    used = {s["file"]: s["demos"] for s in Policy.load(tmp_path / "p.json").sessions}
    assert used == {"demo.mcap": 1} | {Path(e["session"]).name: int(bool(e["success"])) for e in ex.values()}


@pytest.mark.parametrize("args, named", [(["--signals", "bogus"], "features are wrench_ext, wrench_base; got bogus"),
                                         (["--axes", "Fq"], "--axes takes some of Fx,Fy,Fz,Tx,Ty,Tz")])
def test_explore_refuses_bad_success_model_features_before_it_explores(tmp_path, capsys, args, named):
    """The success model's features were read after the whole exploration (minutes of
    simulation and executions): now a bad one is refused first, in one line, with no folder."""
    from forcelfd.cli import main

    code = main(["explore", str(tmp_path / "demo.mcap"), "--out", str(tmp_path / "ex"), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and named in err[0], err
    assert not (tmp_path / "ex").exists()


@pytest.mark.parametrize("kw, named", [({"keyframes": 1}, r"keyframes must be in \[2, 50\], got 1"),
                                       ({"perturbations": 0}, r"perturbations must be in \[1, 10000\], got 0")])
def test_explore_settings_name_the_one_out_of_range(kw, named):
    """It said 'keyframes must be in [2, 50] and perturbations in [1, 10000]' for either."""
    from forcelfd.app.explore import ExploreConfig
    from forcelfd.errors import ConfigError

    with pytest.raises(ConfigError, match=named):
        ExploreConfig(**kw)
