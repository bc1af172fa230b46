"""CI installs and tests exactly as the README says; the CLI fails cleanly on bad input."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands():
    text = (ROOT / "README.md").read_text()
    setup = text.split("## Set up", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```sh\n(.*?)\n```", setup, flags=re.S)


def test_ci_runs_the_readme_install_and_test_commands():
    install, test = _readme_commands()[:2]
    ci = (ROOT / ".ci" / "run").read_text()
    # The install command minus the venv creation/activation and the demo run.
    assert "pip install -e . && forcelfd demo" in install
    assert "\npip install -e .\n" in ci
    assert test.strip() in ci.splitlines()


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "forcelfd", *args], capture_output=True, text=True, timeout=120)


def test_unknown_bench_section_is_one_line_and_nonzero():
    r = _cli("bench", "no-such-section")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "unknown bench section" in lines[0]


def test_help_lists_commands():
    r = _cli("--help")
    assert r.returncode == 0 and "bench" in r.stdout
