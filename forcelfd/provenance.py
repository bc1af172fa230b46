"""Which versions of the libraries made a file: read from the installed distributions'
metadata, nothing imported.  Sessions, policies and evaluation results record them, so two
runs that differ can be told apart by what they ran on (docs/reproduce.md)."""

from __future__ import annotations

import platform

#: what a policy's training depends on (recorded in every policy file)
LEARNING = ("forcelfd", "numpy", "scipy", "hmmlearn", "scikit-learn")
#: what a simulated trial depends on besides them: the world, the dynamics, the bus, the files
WORLD = ("mujoco", "pin", "python-can", "mcap")


def installed_versions(dists, python: bool = True) -> dict:
    """``{"python": ..., dist: version}`` for each of ``dists`` installed (missing ones left out)."""
    import importlib.metadata as md

    out = {"python": platform.python_version()} if python else {}
    for dist in dists:
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            pass
    return out


def run_versions() -> dict:
    """The libraries a run's figures rest on: the learning stack and the simulated world's.  Two
    runs of the same command and seed give the same trials only on the same versions (a MuJoCo
    release moves the simulation's rounding; docs/notes/2026-12-25-mujoco-version-moves-trials.md)."""
    return installed_versions(LEARNING + WORLD)


__all__ = ["LEARNING", "WORLD", "installed_versions", "run_versions"]
