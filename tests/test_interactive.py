"""Interactive teaching in the real loop (simulated CAN nodes, MuJoCo, compensation, FIR,
supervisor): the teacher answers a demonstration request one reaction delay late, the
learners learn from what was executed, GMRa's refit never lowers the likelihood, the session
holds the teaching profile.  Budget: about 30 s (one training set of five demonstrations)."""

import subprocess
import sys

import numpy as np
import pytest

from forcelfd.app.interactive import InteractiveConfig, InteractiveSession
from forcelfd.arbitration import ArbitrationConfig
from forcelfd.confidence import CalibrationConfig
from forcelfd.session import SessionReader
from forcelfd.teaching import teaching_profile


@pytest.fixture(scope="module")
def trained(teach_policy):
    return teach_policy


def test_the_teacher_answers_requests_and_gmra_refits_on_the_corrections(trained):
    folder = trained
    # GMRa's confidence as the plain CDF of training log densities (median tick 0.5) and a
    # default at 0.999: the default holds, requests, and the teacher answers
    cfg = InteractiveConfig(learners=("gmra",), arbitration=ArbitrationConfig(default_confidence=0.999),
                            calibration=CalibrationConfig(reference_quantile=1.0), max_trial_s=6.0)
    out = folder / "requests.mcap"
    with InteractiveSession(str(folder / "policy.json"), [folder / "sessions"], cfg, seed=3, out=out) as s:
        results = s.trials([4, 4], [11, 12])
        takeovers = s.runner.takeovers
        refits = s.refits
    assert all(r["success"] for r in results)
    assert all(r["cycles"]["teacher"] > 0 and r["requests"] >= 1 for r in results)
    assert takeovers and {t["reason"] for t in takeovers} == {"request"}
    assert refits and refits[0]["corrections"] >= 1
    # exact EM from the warm start never lowers the likelihood of the data it refits on
    assert refits[0]["loglik_per_sample_after"] >= refits[0]["loglik_per_sample_before"] - 1e-6
    reader = SessionReader(out)
    events = reader.events
    requests = [e.t_ns for e in events if e.kind == "demo_request"]
    grabs = [e.t_ns for e in events if e.kind == "control" and e.data["source"] == "teacher"]
    assert requests and len(grabs) == len(takeovers)
    # each take-over comes one reaction delay (that trial's teacher's) after the request
    for t in takeovers:
        assert t["reaction_delay_s"] <= t["after_request_s"] <= t["reaction_delay_s"] + 0.002
    profile = teaching_profile(reader)
    total = sum(profile["seconds"].values())
    assert total == pytest.approx(sum(len(d) for d in reader.demos) / 1000.0, abs=0.01)
    assert profile["seconds"]["teacher"] == pytest.approx(sum(r["cycles"]["teacher"] for r in results) / 1000, abs=0.01)
    assert profile["refits"] == len(refits) and profile["requests"] == len(requests)
    conf = [e for e in events if e.kind == "confidence"]
    assert len(conf) > 100 and all(0.0 <= e.data["gmra"] <= 1.0 for e in conf if e.data["gmra"] is not None)
    t = np.array([e.t_ns for e in conf])  # one a 50 Hz tick, at its time, in order
    assert (np.diff(t) > 0).all() and np.median(np.diff(t)) == 20_000_000
    assert reader.metadata["teaching"]["learners"] == ["gmra"]
    _check_control_per_cycle(reader, profile, tmp=folder)


def _check_control_per_cycle(reader, profile, tmp):
    """Every cycle record says who was in control; in a session whose control changes it is
    what the change events give, cycle for cycle, and a copy of the file without the cycle
    fields (as written before them) gives the same profile from the events."""
    from forcelfd.session import CYCLE_FIELDS, SessionWriter
    from forcelfd.teaching import control_from_events, source_names

    names = source_names(reader.metadata["teaching"])
    assert profile["per_cycle"] is True
    changed = 0
    for d in reader.demos:
        field = d.records["control"]
        assert np.array_equal(field, control_from_events(d, reader.events, names))
        changed += int(np.count_nonzero(np.diff(field)))
        c = d.records["confidence_gmra"]
        assert np.all(np.isnan(c) | ((c >= 0) & (c <= 1))) and np.isfinite(c).any()
        w = d.records["control_blend"]
        changes = np.flatnonzero(np.diff(field)) + 1
        changes = changes[d.records["supervisor_state"][changes] == 0]  # a fault's reset holds at once
        assert np.all((w >= 0) & (w <= 1)) and np.all(w[changes] < 1)  # ramps start
    assert changed >= 2  # the teacher took over and let go: the test is about changes
    old = tmp / "old_format.mcap"
    meta = {k: v for k, v in reader.metadata.items() if not k.startswith("forcelfd.")}
    w = SessionWriter(old, meta, block=True, fields=CYCLE_FIELDS, overwrite=True)
    keep = np.dtype([(n, reader.records.dtype.fields[n][0]) for n, *_ in CYCLE_FIELDS])
    for rec in reader.records:
        w.put(np.array(tuple(rec[n] for n in keep.names), dtype=keep))
    for e in reader.events:
        w.event(e.kind, t_ns=e.t_ns, **e.data)
    w.close()
    again = teaching_profile(SessionReader(old))
    assert "control" not in SessionReader(old).records.dtype.names and again["per_cycle"] is False
    assert {k: v for k, v in again.items() if k != "per_cycle"} == {k: v for k, v in profile.items() if k != "per_cycle"}


def test_an_empty_sogp_learns_from_the_teacher_until_it_acts(trained):
    """Seed 001's from-scratch teaching: confidence 0, the default requests, the teacher
    demonstrates, the SOGP learns every tick of it and then acts itself."""
    folder = trained
    cfg = InteractiveConfig(learners=("sogp",), seed_sogp=False, refit=False, max_trial_s=6.0,
                            arbitration=ArbitrationConfig(learn_from=("teacher",)))
    with InteractiveSession(str(folder / "policy.json"), [folder / "sessions"], cfg, seed=5) as s:
        sogp = s.learners["sogp"]
        assert sogp.n_learned == 0
        results = s.trials([4, 4, 4], [31, 32, 33])
    first, last = results[0]["cycles"], results[-1]["cycles"]
    assert first["teacher"] > 0 and results[0]["requests"] >= 1
    taught_ticks = sum(r["cycles"]["teacher"] for r in results) / 20
    assert sogp.n_learned == pytest.approx(taught_ticks, abs=3 * len(results) + 5)
    assert last["sogp"] > 0 and last["sogp"] / sum(last.values()) > first["sogp"] / sum(first.values())


def test_from_a_trained_start_the_learners_do_the_task(trained):
    folder = trained
    cfg = InteractiveConfig(max_trial_s=6.0, refit=False)
    with InteractiveSession(str(folder / "policy.json"), [folder / "sessions"], cfg, seed=4) as s:
        (r,) = s.trials([4], [21])
    c = r["cycles"]
    assert r["success"]
    assert c["gmra"] + c["sogp"] > 0.8 * sum(c.values())
    assert c["teacher"] == 0


def test_teach_command_refuses_an_existing_session_and_needs_demos(trained, tmp_path):
    folder = trained
    out = tmp_path / "t.mcap"
    out.write_bytes(b"keep")
    cmd = [sys.executable, "-m", "forcelfd", "teach", "--policy", str(folder / "policy.json"), "--demos",
           str(folder / "sessions"), "--trials", "1", "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "exists" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert out.read_bytes() == b"keep"
    p = subprocess.run(cmd[:6] + ["--out", str(tmp_path / "u.mcap")], capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "--demos" in p.stderr


def test_teach_scores_each_trial_with_a_success_model_from_its_recorded_force(trained, tmp_path):
    """``forcelfd teach --success-model FILE``: every trial gets ``model_score`` (source
    "model") from the session's recorded force beside the simulation's ``success``, the same
    verdict the model gives applied to that demonstration of the session; a bad model file is
    refused in one line before any trial, and nothing is written."""
    import json

    from test_success import _write_session

    from forcelfd.success import Features, LabelRule, SuccessModel, read_segments

    _write_session(tmp_path / "synthetic.mcap", np.random.default_rng(2), 12, 0.5)
    model = SuccessModel.train(read_segments([tmp_path / "synthetic.mcap"]), Features(), LabelRule())
    model.save(tmp_path / "m.json")
    folder, out = trained, tmp_path / "scored.mcap"
    cmd = [sys.executable, "-m", "forcelfd", "teach", "--policy", str(folder / "policy.json"), "--demos",
           str(folder / "sessions"), "--trials", "2", "--max-trial-s", "3", "--seed", "2", "--json", "--out", str(out)]
    p = subprocess.run(cmd + ["--success-model", str(tmp_path / "m.json")], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    trials = json.loads(p.stdout)["trials"]
    rows = model.apply(read_segments([out], model.features, model.rule))
    assert len(trials) == len(rows) == 2
    for r, row in zip(trials, rows):
        assert r["success_source"] == "simulation" and r["model_score"]["source"] == "model"
        assert r["model_score"]["success"] == row["success"] and r["model_score"]["p_success"] == row["p_success"]
    (tmp_path / "bad.json").write_text("{}")
    p = subprocess.run(cmd[:-1] + [str(tmp_path / "never.mcap"), "--success-model", str(tmp_path / "bad.json")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and len(p.stderr.strip().splitlines()) == 1 and "success model" in p.stderr
    assert not (tmp_path / "never.mcap").exists()


def test_without_a_teacher_nobody_takes_the_handle(trained):
    folder = trained
    cfg = InteractiveConfig(learners=("sogp",), teacher=False, refit=False, max_trial_s=3.0,
                            arbitration=ArbitrationConfig(default_confidence=0.0))
    out = folder / "alone.mcap"
    with InteractiveSession(str(folder / "policy.json"), [folder / "sessions"], cfg, seed=6, out=out) as s:
        (r,) = s.trials([4], [41])
    assert r["cycles"]["teacher"] == 0 and r["cycles"]["default"] <= 1 and r["requests"] == 0
    # the learner took the arm in the trial's first cycle: the profile counts it from there
    profile = teaching_profile(SessionReader(out))
    assert profile["seconds"]["sogp"] == pytest.approx(r["cycles"]["sogp"] / 1000, abs=0.002)


@pytest.mark.parametrize("in_process", [True, False], ids=["in-process", "device-process"])
def test_on_the_wall_clock_the_learners_run_with_the_live_view_and_learn_in_the_slack(trained, in_process):
    """``forcelfd teach --realtime --live`` in both wirings (``--in-process``: the devices
    in threads of the loop's process; else the world, the teacher and the simulated nodes in a
    device process, tests/test_teach_process.py).  The SOGP's updates are a slack task of the
    loop's clock in this process (none at the tick): what was queued is learned or still
    queued, never lost; the live view publishes from here;
    the session records who was in control every cycle.  Nothing here is timed, and nothing
    asks for the teacher: on a busy machine stale samples trip the supervisor, and each trip
    hands the arm to the default, so who acts in 2 s depends on the machine."""
    folder = trained
    cfg = InteractiveConfig(max_trial_s=2.0, refit=False, realtime=True, live=0, in_process=in_process)
    queued = []
    out = folder / f"wall-{'in' if in_process else 'device'}.mcap"
    with InteractiveSession(str(folder / "policy.json"), [folder / "sessions"], cfg, seed=5, out=out) as s:
        sogp = s.learners["sogp"]
        seeded = sogp.n_learned
        s.source.add_learning_listener(lambda x, y, who, q: queued.append(who))
        assert s.session.config.realtime and s.session.live is not None
        assert hasattr(s.session, "world") == in_process  # the world is in the loop's process, or not
        (r,) = s.trials([4], [31])
        pending = len(sogp.pending)
        published = s.session.live.published
    assert sogp.n_learned - seeded + pending == len(queued)
    assert published > 0 and sum(r["cycles"].values()) > 0
    reader = SessionReader(out)
    (demo,) = reader.demos
    assert reader.metadata["teaching"]["learners"] == ["gmra", "sogp"]
    assert np.isin(demo.records["control"], [0, 1, 2, 3]).all()
    # the ticks' confidence events, written in the slack: none lost, each at its tick's time
    t = np.array([e.t_ns for e in reader.events if e.kind == "confidence"])
    assert len(t) > 1 and (np.diff(t) > 0).all() and np.median(np.diff(t)) >= 20_000_000  # faults delay ticks


def test_wall_clock_settings_need_the_wall_clock():
    with pytest.raises(Exception, match="--realtime"):
        InteractiveConfig(cpu=1)


def test_demonstrations_other_than_the_policys_sessions_are_warned(trained):
    """The confidence is calibrated and the refits trained on the demonstrations given: when they
    are not the policy's own training sessions (by SHA-256) the session says so, once."""
    import warnings

    from forcelfd.app.interactive import _warn_unless_trained_on
    from forcelfd.dataset import file_sha256
    from forcelfd.errors import ForceLfdWarning
    from forcelfd.policy import Policy

    folder = trained
    policy = Policy.load(folder / "policy.json")
    own = [{"sha256": file_sha256(f)} for f in sorted((folder / "sessions").glob("*.mcap"))]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _warn_unless_trained_on(policy, "policy.json", own)  # its own sessions: nothing
    with pytest.warns(ForceLfdWarning, match=r"not all the sessions policy.json was trained on \(not given: "):
        _warn_unless_trained_on(policy, "policy.json", [{"sha256": "0" * 64}])


@pytest.mark.parametrize("flag, value, message", [
    ("--default-confidence", "2", "--default-confidence must be in [0, 1) (below the teacher's), got 2.0"),
    ("--default-confidence", "nan", "--default-confidence must be in [0, 1)"),
    ("--blend-s", "-1", "--blend-s must be a finite number of seconds >= 0, got -1.0"),
])
def test_teach_names_the_option_it_refuses(trained, tmp_path, capsys, flag, value, message):
    """Its arbitration settings checked as the options the user gave (they were named
    ArbitrationConfig.default_confidence), before anything is built or written."""
    from forcelfd.cli import main

    folder = trained
    code = main(["teach", "--policy", str(folder / "policy.json"), "--demos", str(folder / "sessions"),
                 "--out", str(tmp_path / "t.mcap"), flag, value])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0] and not (tmp_path / "t.mcap").exists()
