"""Child processes read from /proc, for the tests that kill a command and check what it leaves
behind (test_cli_signals, test_sim_process, test_reliability_values)."""

from __future__ import annotations

import os


def children(pid: int, cmdline_has: bytes | None = None) -> list[int]:
    """The processes whose parent is ``pid`` (those whose command line contains ``cmdline_has``)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                if int(fields[1]) != pid:
                    continue
                if cmdline_has is not None:
                    with open(f"/proc/{entry}/cmdline", "rb") as f:
                        if cmdline_has not in f.read():
                            continue
            except OSError:
                continue
            out.append(int(entry))
    return out


def running(pid: int) -> bool:
    """Exists and is not a zombie (an exited child waits for its new parent to reap it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
