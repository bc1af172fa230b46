"""Fuzzing every command's argument parser (issue 26): any command line gives a parsed result or
one line on stderr with exit code 2 (0 after ``--help``), never a traceback or a hang.

The command lines are parsed as :func:`forcelfd.cli.main` parses them, by its own
:func:`forcelfd.cli.parser_for`, and nothing runs: each is the command's name, then up to six
groups of tokens drawn from that command's own options (read from its ``--help``), an option
with a value, values a careless or hostile user types (negative, huge, non-finite, empty, lists
with holes, paths that are not there, newlines, direction marks, other commands' flags) and
random text.  ``parser_for`` builds the parser of the command ``argv`` names (2-6 ms, mostly
argparse's gettext look-ups), the same for every ``argv`` that starts with that command, so it is
built once per command and each example is one ``parse_args`` (11 x 600 = 6,600 command lines,
8.5 s of CPU with the imports, 11 s of wall time at load 5).
FORCELFD_FUZZ_SCALE multiplies the count.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from forcelfd.cli import COMMANDS, parser_for

_SCALE = float(os.environ.get("FORCELFD_FUZZ_SCALE", "1"))
FUZZ = settings(max_examples=max(1, round(600 * _SCALE)), deadline=2000, suppress_health_check=list(HealthCheck))

VALUES = ["", " ", "-", "--", "-1", "0", "1", "2", "-0", "007", "0x10", "1e400", "-1e400", "nan", "inf", "-inf", "1.5",
          "1e-320", "99999999999999999999999999", str(2**32), str(2**63), "x", "a,b", "1,2,,3", ",", "1..10", "3-1",
          "random", "all", "none", "ball-in-box", "pouring", "gmra", "gmr", "static", "dynamic", "socketcan:can0",
          "virtual:", ":", "@", "can0@0", "socketcan:can0@-5", "/dev/null", "/nonexistent/x.mcap", ".", "x.json",
          "ü", "\u202e", "a\nb", "=", "--seed=-1", "--json=1", "x" * 300]


PARSERS: dict = {}


def _parser(argv: list[str]) -> argparse.ArgumentParser:
    """``parser_for(argv)``, built once per command (the one ``argv`` starts with)."""
    key = argv[0] if argv and not argv[0].startswith("-") else None
    if key is None:
        return parser_for(argv)
    if key not in PARSERS:
        PARSERS[key] = parser_for(argv)
    return PARSERS[key]


def _run(argv: list[str]) -> tuple[int | None, str]:
    """(exit code or None when parsed, stderr) of parsing ``argv``; any other exception escapes."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            args = _parser(argv).parse_args(argv)
        except SystemExit as exit_:
            return exit_.code, err.getvalue()
    assert isinstance(args, argparse.Namespace)
    return None, err.getvalue()


def _options(command: str) -> list[str]:
    """The options the command's ``--help`` names."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        _parser([command]).parse_args([command, "--help"])
    return sorted(set(re.findall(r"(?<![\w-])--?[a-zA-Z][\w-]*", out.getvalue())))


OPTIONS = {name: _options(name) for name in COMMANDS}
_other = sorted({o for opts in OPTIONS.values() for o in opts})


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_the_help_names_the_commands_options(command):
    assert "--seed" in OPTIONS[command] and "--json" in OPTIONS[command] and "--help" in OPTIONS[command]


def _argv(command: str):
    """The command lines of ``command`` (built once: a strategy built per example costs more
    than the parse)."""
    opts = st.sampled_from(OPTIONS[command])
    values = st.sampled_from(VALUES)
    token = (opts | values | st.sampled_from(_other) | st.text(max_size=8).filter(lambda t: "\x00" not in t)
             | st.builds(lambda o, v: f"{o}={v}", opts, values))
    pair = st.tuples(opts, values).map(list)  # an option and a value: the type checks are reached
    groups = st.lists(pair | token.map(lambda t: [t]), max_size=6)
    return groups.map(lambda gs: [command] + [t for g in gs for t in g
                                              if "--help" not in t and t not in ("-h", "--version")])


ARGV = {name: _argv(name) for name in COMMANDS}


@pytest.mark.parametrize("command", sorted(COMMANDS))
@FUZZ
@given(data=st.data())
def test_any_command_line_parses_or_is_one_line(command, data):
    argv = data.draw(ARGV[command])
    code, err = _run(argv)
    if code is None:
        return
    assert code == 2, (argv, code, err)
    lines = err.strip("\n").split("\n")
    # one line of argparse's message (a value holding a newline is quoted with its repr)
    # (unrecognized arguments are the top-level parser's: "forcelfd: error: ...")
    assert len(lines) == 1 and lines[0].startswith((f"forcelfd {command}: error: ", "forcelfd: error: ")), (argv, err)
    assert "Traceback" not in err


def test_help_and_version_exit_zero():
    for argv in (["--help"], ["--version"], ["train", "--help"], ["replay", "-h"]):
        assert _run(argv)[0] == 0


def test_a_value_with_a_newline_or_a_direction_mark_stays_on_one_line(capsys):
    """What the fuzzing found: argparse put the value into its message as it was typed."""
    assert _run(["filter", "a\nb", "x\u202ey"]) == (2, "forcelfd: error: unrecognized arguments: a\\nb x\\u202ey "
                                                     "(see forcelfd --help)\n")
