"""``forcelfd demo`` end to end on a small set (five demonstrations from position 4): teach,
learn, reproduce, summary.  Budget: about 45 s on the 2-core machine."""

import json
import tempfile
from pathlib import Path

import pytest

from forcelfd.cli import main
from forcelfd.session import SessionReader


@pytest.fixture(scope="module")
def demo_run():
    with tempfile.TemporaryDirectory(prefix="forcelfd-demo-") as tmp:
        out = Path(tmp) / "demo"
        # seed 1, the paper's kind of set (no random starts) and rule (phi = 0.3): MIFS-U picks
        # Tz, Tx (sensor axes, the ball-in-box default) and the 3-state GMRa policy takes the
        # ball out from position 4 in 1.76 s, the teacher in 1.83 s (measured); four
        # demonstrations are a small training set: it fails the random start.  The paper's inputs
        # too: the wrench alone (--joint-inputs none)
        rc = main(["demo", "--demos", "5", "--positions", "4", "--random-trials", "1", "--max-trial-s", "3",
                   "--states", "2-3", "--seed", "1", "--random-demos", "0", "--phi", "0.3", "--joint-inputs", "none",
                   "--out", str(out)])
        yield rc, out, json.loads((out / "results.json").read_text())


def test_demo_teaches_learns_and_reproduces(demo_run, capsys):
    rc, out, res = demo_run
    assert rc == 0
    sessions = sorted((out / "sessions").glob("*.mcap"))
    demos = [d for s in sessions for d in SessionReader(s).demos]
    assert len(demos) == 5 and all(d.labels["initial_position"] == 4 and d.labels["success"] for d in demos)
    import importlib.metadata as md
    assert res["versions"]["mujoco"] == md.version("mujoco") and res["versions"]["pin"] == md.version("pin")
    tr = res["training"]
    assert tr["demos"] == 5 and tr["states"] in (2, 3) and 1 <= len(tr["selected"]) <= 6
    rows = {(r["controller"], r["experiment"]): r for r in res["summary"]}
    assert rows[("teacher", "positions")]["n"] == 5 and rows[("teacher", "positions")]["success"] == 1.0
    # the learned policy takes the ball out from the position it was taught, in about the teacher's time
    gmra = rows[("GMRa", "positions")]
    assert gmra["n"] == 1 and gmra["success"] == 1.0
    assert 0.5 < gmra["mean_s"] / rows[("teacher", "positions")]["mean_s"] < 2.0
    for name in ("GMR", "hand-coded", "random"):
        assert rows[(name, "positions")]["n"] == 1
    assert {r["controller"] for r in res["trials"] if r["experiment"] == "random"} == {"teacher", "GMRa", "GMR"}


def test_demo_summary_table_shows_the_measured_figures(demo_run):
    _, out, res = demo_run
    text = res["text"]
    assert text == (out / "report.md").read_text().split("```\n")[1].rstrip("\n")
    assert f"MIFS-U selected inputs: {', '.join(res['training']['selected'])}" in text
    assert f"BIC with T/tau chose {res['training']['states']} HMM states" in text
    assert f"plain BIC: {res['training']['choices']['bic']}" in text
    assert res["training"]["joint_inputs"] == [] and "joint inputs" not in text  # --joint-inputs none
    line = next(l for l in text.splitlines() if l.strip().startswith("teacher"))
    t = [r for r in res["trials"] if r["controller"] == "teacher" and r["experiment"] == "positions"]
    assert "5/5" in line and f"{sum(r['time_s'] for r in t) / 5:.2f}" in line


def test_demo_argument_errors_are_one_line(capsys):
    assert main(["demo", "--positions", "random"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--positions" in err[0]
    assert main(["demo", "--random-trials", "-1"]) == 2
    capsys.readouterr()
    assert main(["demo", "--joint-inputs", "9", "--out", "/nonexistent/never-written"]) == 2  # before teaching
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "joint_inputs must be distinct joint numbers 1-6" in err[0]


@pytest.fixture(scope="module")
def pouring_run():
    with tempfile.TemporaryDirectory(prefix="forcelfd-demo-pour-") as tmp:
        out = Path(tmp) / "demo"
        rc = main(["demo", "--task", "pouring", "--bottles", "1", "--conditions", "trained", "--states", "2-3",
                   "--seed", "0", "--out", str(out), "--json"])
        yield rc, out, json.loads((out / "results.json").read_text())


def test_pouring_demo_teaches_one_bottle_and_pours_from_each_trained_level(pouring_run):
    rc, out, res = pouring_run
    assert rc == 0 and res["task"] == "pouring"
    demos = [d for s in sorted((out / "sessions").glob("*.mcap")) for d in SessionReader(s).demos]
    # one full bottle: four consecutive drinks, the fill level going down by what was poured
    assert len(demos) == 4 and [d.labels["fill_level"] for d in demos] == [0, 1, 2, 3]
    fills = [d.labels["fill_ml"] for d in demos]
    assert all(a > b for a, b in zip(fills, fills[1:]))
    te = res["teacher"]
    assert te["n"] == 4 and all(abs(v - 100.0) <= 20.0 for v in te["poured_ml"])  # the teacher's tolerance
    assert res["training"]["demos"] == 4 and res["training"]["states"] in (2, 3)
    # the policy pours once from each trained level, and only from those (--conditions trained)
    rows = res["summary"]
    assert {r["condition"] for r in rows} == {"trained"} and sum(r["n"] for r in rows) == 4
    assert sorted(r["start_ml"] for r in rows) == sorted(round(f, 1) for f in fills)  # the trained levels
    for r in rows:
        assert all(v >= 0 for v in r["poured_ml"]) and 0.0 <= r["within"] <= 1.0
    volume, both = (t for t in res["targets"] if t["met"] is not None)
    within = sum(round(r["within"] * r["n"]) for r in rows) / 4
    assert volume["n"] == 4 and volume["measured"] == pytest.approx(within) and volume["met"] == (within >= 0.9)
    ok = sum(round(r["success"] * r["n"]) for r in rows) / 4
    assert both["measured"] == pytest.approx(ok) and ok <= within and both["met"] == (ok >= 0.9)
    assert within == pytest.approx(sum(abs(t["poured_ml"] - 100) <= 15 for t in res["trials"]) / 4)


def test_pouring_demo_summary_prints_every_drink(pouring_run):
    _, out, res = pouring_run
    text = res["text"]
    assert text == (out / "report.md").read_text().split("```\n")[1].rstrip("\n")
    assert f"MIFS-U selected inputs: {', '.join(res['training']['selected'])} (+ q1-q6)" in text
    te = res["teacher"]
    assert f"teacher: {round(te['within'] * 4)}/4 drinks within 100 +/- 15 ml" in text
    lines = [l for l in text.splitlines() if l.strip().startswith("trained")]
    assert len(lines) == 4
    for r in res["summary"]:
        assert any(f"{r['fill_ml']:.0f}" in l and ", ".join(f"{v:.0f}" for v in r["poured_ml"]) in l for l in lines)


def test_pouring_demo_argument_errors_are_one_line(capsys):
    for args in (["--bottles", "0"], ["--pour-trials", "0"], ["--conditions", "sideways"]):
        assert main(["demo", "--task", "pouring", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err


@pytest.mark.parametrize("task, args, flag", [("pouring", ["--positions", "3"], "--positions"),
                                             ("pouring", ["--k", "3"], "--k"),
                                             ("pouring", ["--end-at-success"], "--end-at-success"),
                                             ("pouring", ["--no-end-at-success"], "--end-at-success"),
                                             ("ball-in-box", ["--bottles", "2"], "--bottles")])
def test_the_other_tasks_demo_options_are_refused_not_ignored(capsys, tmp_path, task, args, flag):
    out = tmp_path / "demo"
    assert main(["demo", "--task", task, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{flag} does not apply to the {task} demo" in err[0] and not out.exists()


def test_demo_defaults_are_the_papers_configuration():
    import argparse

    from forcelfd.commands import demo
    from forcelfd.learn import DEFAULT_CRITERION
    from forcelfd.registry import get_task

    p = argparse.ArgumentParser()
    demo.add_arguments(p)
    random_demos, mifs = demo.learning_choices(p.parse_args([]))
    assert random_demos == 0 and mifs.k is None and mifs.phi == 0.3  # ten positions x four, zeta >= 0.3
    assert p.parse_args([]).joint_inputs == "none" and p.parse_args([]).demos == 40  # the wrench alone
    assert DEFAULT_CRITERION == "bic-ess" and get_task("ball-in-box").wrench_frame == "base"  # the robot frame
    random_demos, mifs = demo.learning_choices(p.parse_args(["--demos", "10", "--random-demos", "5", "--k", "6"]))
    assert random_demos == 5 and mifs.k == 6 and mifs.phi is None
    with pytest.raises(SystemExit):  # --k and --phi exclude each other (argparse: exit 2)
        p.parse_args(["--k", "3", "--phi", "0.3"])


def test_training_schedule_adds_random_starts_after_the_paper_order():
    from forcelfd.task import training_schedule

    assert training_schedule(40, list(range(1, 11))) == [p for p in range(1, 11) for _ in range(4)]
    s = training_schedule(40, list(range(1, 11)), 20)
    assert s[:20] == [p for p in range(1, 11) for _ in range(2)] and s[20:] == ["random"] * 20
    assert training_schedule(3, [4], 3) == ["random"] * 3
    with pytest.raises(Exception, match="at least one demonstration"):
        training_schedule(0, [4])


def test_random_demos_argument_is_checked_before_teaching(capsys):
    for bad in ("-1", "41"):
        assert main(["demo", "--demos", "40", "--random-demos", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--random-demos" in err[0]
    assert main(["demo", "--k", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "k must be a positive integer" in err[0]


def test_teleop_random_demos_start_the_last_demonstrations_at_random(tmp_path, capsys):
    """forcelfd teleop --random-demos: the schedule's last demonstrations start at random
    positions (the ball somewhere on the floor, not at one of the ten), recorded and labelled."""
    out = tmp_path / "mixed.mcap"
    assert main(["teleop", "--demos", "3", "--random-demos", "2", "--out", str(out), "--seed", "3", "--json"]) == 0
    demos = SessionReader(out).demos
    assert [d.labels["initial_position"] for d in demos] == [1, "random", "random"]
    assert all(d.labels["success"] for d in demos)  # the teacher takes it out from anywhere
    assert main(["teleop", "--demos", "3", "--random-demos", "4", "--out", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--random-demos" in err[-1]
    assert main(["teleop", "--task", "pouring", "--random-demos", "1", "--out", str(tmp_path / "p.mcap")]) == 2
    assert "an option of tasks with positional starts" in capsys.readouterr().err
