"""SIGTERM takes Ctrl-C's way out of a command: a replay on two trial workers stopped by
``kill`` exits with 143 and one line, and its workers do not go on computing without it
(before, they ran the queued trials for minutes after the parent had gone)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
from procs import children, running


def _ours(lines: list[str]) -> list[str]:
    """stderr less what joblib's loky resource tracker writes: a separate process that shares
    the command's stderr and, on a busy machine, may warn about a semaphore already unlinked
    after the command's own last line (joblib/joblib#1091; the tracker reports when its parent
    has exited, so the order cannot be the command's)."""
    out, in_tracker = [], False
    for ln in lines:
        if "loky/backend/resource_tracker.py" in ln:
            in_tracker = True
        elif not (in_tracker and ln.startswith(" ")):
            in_tracker = False
            out.append(ln)
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig,code,word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_a_signal_stops_replay_and_its_workers(sig, code, word):
    cmd = [sys.executable, "-m", "forcelfd", "replay", "--controller", "teacher", "--trials", "40",
           "--positions", "random", "--jobs", "2", "--max-trial-s", "60", "--no-record", "--seed", "3", "--json"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        workers = set()
        deadline = time.monotonic() + 180  # a busy machine: wait for the workers, not for a time
        while time.monotonic() < deadline and len(workers) < 2 and p.poll() is None:
            time.sleep(0.5)
            workers = set(children(p.pid, b"loky"))
        assert p.poll() is None and len(workers) >= 2, "the replay's trial workers did not start"
        time.sleep(2.0)  # let them take trials
        p.send_signal(sig)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == code
    lines = err.decode().strip().splitlines()
    assert _ours(lines)[-1] == f"forcelfd replay: {word}", lines[-3:]
    assert out == b""  # no partial results printed as if complete
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and any(running(w) for w in workers):
        time.sleep(0.2)
    assert not any(running(w) for w in workers)
