"""The real-time path never imports the learning stack or matplotlib (checked in a fresh interpreter)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import pytest

REALTIME = [
    "forcelfd.robot",
    "forcelfd.ftcal",
    "forcelfd.filters",
    "forcelfd.payload",
    "forcelfd.teleop",
    "forcelfd.rendering",
    "forcelfd.safety",
    "forcelfd.clock",
    "forcelfd.loop",
    "forcelfd.session",
    "forcelfd.gmr",
    "forcelfd.policy",
    "forcelfd.devices",
    "forcelfd.sim",
    "forcelfd.commands.teleop",
    "forcelfd.commands.inspect",
]
FORBIDDEN = ("hmmlearn", "sklearn", "matplotlib")

PROBE = """
import importlib, json, sys
mods = json.loads(sys.argv[1])
out = {}
for m in mods:
    importlib.import_module(m)
    out[m] = sorted(k for k in sys.modules if k.split('.')[0] in %r)
print(json.dumps(out))
""" % (FORBIDDEN,)


def _leaks(mods: list[str]) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, json.dumps(mods)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_realtime_modules_do_not_import_the_learning_stack():
    present = [m for m in REALTIME if importlib.util.find_spec(m) is not None]
    assert "forcelfd.loop" in present and "forcelfd.session" in present
    together = _leaks(present)
    if together[present[-1]]:
        # Something leaked: import each module alone to name the one that did.
        culprits = {m: _leaks([m])[m] for m in present}
        pytest.fail(f"real-time modules import the learning stack: { {m: v for m, v in culprits.items() if v} }")


@pytest.mark.parametrize("name", FORBIDDEN)
def test_the_probe_would_see_a_leak(name):
    """The check itself can fail: importing a forbidden package is reported."""
    if importlib.util.find_spec(name) is None:
        pytest.skip(f"{name} not installed")
    code = PROBE.replace("importlib.import_module(m)", "importlib.import_module(m); importlib.import_module(%r)" % name)
    out = subprocess.run([sys.executable, "-c", code, json.dumps(["forcelfd.errors"])], capture_output=True, text=True,
                         timeout=120)
    assert json.loads(out.stdout)["forcelfd.errors"] != []
