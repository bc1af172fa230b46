"""``forcelfd demo`` end to end on a small set (four demonstrations from position 4): teach,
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
        # seed 1: MIFS-U picks Tz, Tx (sensor axes, the ball-in-box default) and the 3-state
        # GMRa policy takes the ball out from position 4 in 1.76 s, the teacher in 1.83 s
        # (measured); four demonstrations are a small training set: it fails the random start
        rc = main(["demo", "--demos", "4", "--positions", "4", "--random-trials", "1", "--max-trial-s", "3",
                   "--states", "2-3", "--seed", "1", "--out", str(out)])
        yield rc, out, json.loads((out / "results.json").read_text())


def test_demo_teaches_learns_and_reproduces(demo_run, capsys):
    rc, out, res = demo_run
    assert rc == 0
    sessions = sorted((out / "sessions").glob("*.mcap"))
    demos = [d for s in sessions for d in SessionReader(s).demos]
    assert len(demos) == 4 and all(d.labels["initial_position"] == 4 and d.labels["success"] for d in demos)
    tr = res["training"]
    assert tr["demos"] == 4 and tr["states"] in (2, 3) and 1 <= len(tr["selected"]) <= 6
    rows = {(r["controller"], r["experiment"]): r for r in res["summary"]}
    assert rows[("teacher", "positions")]["n"] == 4 and rows[("teacher", "positions")]["success"] == 1.0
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
    assert f"BIC chose {res['training']['states']} HMM states" in text
    line = next(l for l in text.splitlines() if l.strip().startswith("teacher"))
    t = [r for r in res["trials"] if r["controller"] == "teacher" and r["experiment"] == "positions"]
    assert "4/4" in line and f"{sum(r['time_s'] for r in t) / 4:.2f}" in line


def test_demo_argument_errors_are_one_line(capsys):
    assert main(["demo", "--positions", "random"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--positions" in err[0]
    assert main(["demo", "--random-trials", "-1"]) == 2
