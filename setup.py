"""Build of the one compiled part, ``forcelfd._ikstep`` (the teleop step on Pinocchio's C++
algorithms; forcelfd/_ikstep.cpp says why).  Everything else is in pyproject.toml.

The extension is header-only against Pinocchio, Eigen and Boost, whose headers come with the
build requirements ``pin`` and ``cmeel-eigen`` (pyproject.toml, [build-system]).  It is
optional: without a C++ compiler or those headers the install goes on without it, and
``forcelfd.teleop`` keeps its Python step (``forcelfd.sim.TeachConfig.ik``; ``forcelfd bench
loop`` reports which one ran).
"""

from __future__ import annotations

import sys
from pathlib import Path

from setuptools import Extension, setup


def _cmeel_include_dirs() -> list[str]:
    """``cmeel.prefix/include`` directories on sys.path holding Pinocchio and Eigen."""
    dirs = []
    for entry in sys.path:
        inc = Path(entry) / "cmeel.prefix" / "include"
        if inc.is_dir():
            dirs.append(inc)
            if (inc / "eigen3").is_dir():
                dirs.append(inc / "eigen3")
    return [str(d) for d in dict.fromkeys(dirs)]


include_dirs = _cmeel_include_dirs()
ext_modules = []
if include_dirs:
    ext_modules.append(
        Extension(
            "forcelfd._ikstep",
            ["forcelfd/_ikstep.cpp"],
            include_dirs=include_dirs,
            language="c++",
            # Pinocchio's joint variant has more than Boost.MPL's default 20 types (the
            # definitions its CMake config exports to every user of its headers)
            define_macros=[
                ("BOOST_MPL_LIMIT_LIST_SIZE", "30"),
                ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
                ("BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", None),
                ("BOOST_FUSION_INVOKE_MAX_ARITY", "12"),
            ],
            extra_compile_args=["-std=c++17", "-O2", "-g0", "-DNDEBUG"],
            optional=True,
        )
    )

setup(ext_modules=ext_modules)
