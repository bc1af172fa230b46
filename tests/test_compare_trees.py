"""experiments/compare_trees.py run as a user runs it, against the tree's own last commit: both
trees' cycles timed, every path's records hashed, and (in a clean checkout) the same sessions.
Budget: about 15 s (six short runs in subprocesses)."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs a git checkout")


def test_compare_trees_against_head():
    done = subprocess.run([sys.executable, str(ROOT / "experiments" / "compare_trees.py"), "--base", "HEAD",
                           "--rounds", "1", "--cycles", "300", "--json"], capture_output=True, text=True, timeout=180,
                          cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    r = json.loads(done.stdout)
    assert r["base"] == "HEAD" and r["rounds"] == 1 and r["cycles"] == 300
    clean = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip() == ""
    for path in ("hand-coded", "teacher", "teleop", "teach"):
        row = r[path]
        for tree in ("base", "this"):
            assert row[tree]["cycle_us"] > 0 and row[tree]["cpu_us_per_cycle"] > 0
            assert len(row[tree]["sha256"]) == 64
        assert row["ratio_base_over_this"] > 0
        if clean:  # the same code: the same records, bit for bit
            assert row["same_sessions"] and row["base"]["sha256"] == row["this"]["sha256"]
