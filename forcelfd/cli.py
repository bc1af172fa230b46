"""The ``forcelfd`` command line.

Subcommands live in ``forcelfd.commands.<name>`` and are imported only when used (a lazy
registry, as python-can does for its interfaces), so ``forcelfd --help`` stays fast and the
real-time commands never import the learning stack.  Each command module provides::

    HELP: str                                   # one line for ``forcelfd --help``
    def add_arguments(parser) -> None           # its own options
    def run(args) -> int                        # exit code

Every command gets ``--seed`` (checked here: :func:`seed_value`) and ``--json`` from here, and
the commands that write files check their outputs with :func:`check_outputs`.  User errors
(:class:`forcelfd.errors.ForceLfdError`) end in one line on stderr and a non-zero exit code;
anything else is an internal error and keeps its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.metadata
import importlib.util
import json
import os
import signal
import sys
import threading
import warnings
from pathlib import Path

from .errors import ConfigError, ForceLfdError

# numpy's legacy RandomState, and so scikit-learn's and hmmlearn's random_state, take seeds
# in [0, 2**32 - 1]; numpy's Generator takes any non-negative integer
SEED_MAX = 2**32 - 1

# name -> (module, one-line help).  Keep the help here so --help imports nothing.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("forcelfd.commands.demo", "run the whole pipeline (teach, learn, reproduce) on the simulated default"),
    "teleop": ("forcelfd.commands.teleop", "teach: run the 1 kHz haptic teleoperation loop and record sessions"),
    "identify": ("forcelfd.commands.identify", "identify the empty container's payload (mass, centre of mass, sensor bias) and write a payload file"),
    "train": ("forcelfd.commands.train", "learn: select inputs (MIFS-U), fit an HMM (BIC), write a GMRa policy"),
    "teach": ("forcelfd.commands.teach", "teach interactively: a learner in the loop, the teacher takes over, the learner learns"),
    "replay": ("forcelfd.commands.replay", "reproduce: run a policy in closed loop on the simulated arm"),
    "evaluate": ("forcelfd.commands.evaluate", "reproduce the paper's experiments as tables and figures"),
    "inspect": ("forcelfd.commands.inspect", "print what a session file holds"),
    "export": ("forcelfd.commands.export", "write sessions as Parquet, CSV, a LeRobot dataset or ROS 2 MCAP"),
    "filter": ("forcelfd.commands.filter", "design a CLS low-pass FIR filter and print its measured figures"),
    "cutoff": ("forcelfd.commands.cutoff", "estimate a payload's vibration frequency from a recorded wrench"),
    "bus-budget": ("forcelfd.commands.bus_budget", "CAN bus load of one 1 kHz cycle"),
    "success-model": ("forcelfd.commands.success_model", "success models: tell success from failure by the recorded force (train, evaluate, apply)"),
    "explore": ("forcelfd.commands.explore", "SAIL: perturb a demonstration's keyframes, simulate, keep the top quarter, execute and label"),
    "bench": ("forcelfd.commands.bench", "run benchmarks and print their figures as JSON"),
}


def _available() -> dict[str, tuple[str, str]]:
    """Commands whose module exists (a command lands with its issue)."""
    out = {}
    for name, (mod, help_) in COMMANDS.items():
        if importlib.util.find_spec(mod) is not None:
            out[name] = (mod, help_)
    return out


class _Parser(argparse.ArgumentParser):
    """argparse with its errors in one line, as the commands' own errors are."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def one_line(text: str) -> str:
    """``text`` with what is not printable (a newline, a terminal's control or direction
    characters a value may carry) escaped as Python writes it: an error stays one line."""
    return text if text.isprintable() else "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


@contextlib.contextmanager
def script_errors(name: str):
    """For the diagnostics in ``experiments/``: forcelfd's errors, a file that cannot be read
    and a value that cannot be parsed end as one line, ``NAME: error: ...``, and exit 1, as the
    commands' errors do (``with script_errors("bic_ess"): main()``)."""
    import pickle
    import zipfile

    try:
        yield
    except (ForceLfdError, OSError, ValueError, pickle.UnpicklingError, zipfile.BadZipFile) as err:
        raise SystemExit(f"{name}: error: {one_line(str(err))}") from None


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--seed", type=seed_value, default=0,
                        help=f"random seed, 0 to {SEED_MAX} (default 0); the same seed gives the same result")
    common.add_argument("--json", action="store_true", help="print the results as one JSON object on stdout")

    parser = _Parser(
        prog="forcelfd",
        description="Force-based learning from demonstration through haptic teleoperation.",
        epilog="Run 'forcelfd COMMAND --help' for a command's options.",
    )
    parser.add_argument("--version", action="version", version=f"forcelfd {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (mod, help_) in _available().items():
        p = sub.add_parser(name, help=help_, description=help_, parents=[common])
        p.set_defaults(_module=mod)
        # Arguments are added lazily in main() for the chosen command only.
    return parser


def seed_value(text: str) -> int:
    """``--seed``: an integer in [0, SEED_MAX]; anything else is a parse error (one line)."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to {SEED_MAX}, got {text!r}")
    return value


def check_outputs(outputs, inputs=(), overwrite: bool = False) -> None:
    """Before a command does anything: none of ``outputs`` (files, or folders it fills) is one
    of its ``inputs`` (whatever ``--overwrite`` says), and none exists (a folder: holds
    anything) unless ``overwrite``.  ConfigError, one line."""
    inputs = [Path(p) for p in inputs if p is not None]
    for out in map(Path, outputs):
        for i in inputs:
            if _same_file(out, i):
                raise ConfigError(f"{out} is one of this command's inputs; write somewhere else")
        if overwrite or not os.path.lexists(out):
            continue
        if out.is_dir():
            if next(out.iterdir(), None) is not None:
                raise ConfigError(f"{out} is a folder that holds files; choose another, or pass --overwrite")
        else:
            raise ConfigError(f"{out} exists; choose another name, or pass --overwrite to replace it")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return a.resolve() == b.resolve()


def _version() -> str:
    try:
        return importlib.metadata.version("forcelfd")
    except Exception:
        return "unknown"


def parser_for(argv: list[str]) -> argparse.ArgumentParser:
    """The parser of the command line ``argv``: every command's name, and the options of the
    command ``argv`` names (its module imported, nothing run).  ``parser_for(argv).parse_args(argv)``
    is what :func:`main` parses: a Namespace, or SystemExit (2 and one line on stderr for a bad
    command line, 0 after ``--help`` or ``--version``)."""
    parser = build_parser()
    # Find the command first, then let its module add its own arguments.
    cmd = next((a for a in argv if not a.startswith("-")), None)
    avail = _available()
    if cmd in avail:
        module = importlib.import_module(avail[cmd][0])
        subparser = parser._subparsers._group_actions[0].choices[cmd]  # noqa: SLF001 - argparse has no public accessor
        module.add_arguments(subparser)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C's KeyboardInterrupt would be, so that a command stopped by a
    scheduler or ``kill`` takes Ctrl-C's way out: its parallel trial workers stopped, its
    sessions closed.  (The 1 kHz loop installs its own handlers while it runs: there SIGTERM is a
    safe stop, as Ctrl-C.)"""


def _terminate(signum, frame):
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = parser_for(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    module = importlib.import_module(args._module)
    main_thread = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    shown = warnings.showwarning
    warnings.showwarning = _one_line_warning(args.command, shown)
    try:
        return int(module.run(args) or 0)
    except ForceLfdError as err:
        print(f"forcelfd {args.command}: error: {err}", file=sys.stderr)
        return err.exit_code
    except Terminated:
        print(f"forcelfd {args.command}: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"forcelfd {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 141
    finally:
        warnings.showwarning = shown
        if main_thread:
            signal.signal(signal.SIGTERM, signal.SIG_DFL if old is None else old)


def _one_line_warning(command: str, shown):
    """``warnings.showwarning`` for a command: forcelfd's own warnings (a truncated session
    read as far as it goes) as one line, ``forcelfd CMD: warning: ...``, as its errors are;
    other libraries' keep their source line for whoever reports them."""

    def show(message, category, filename, lineno, file=None, line=None):
        if not category.__module__.startswith("forcelfd"):
            return shown(message, category, filename, lineno, file, line)
        print(f"forcelfd {command}: warning: {one_line(str(message))}", file=sys.stderr if file is None else file)

    return show


def print_json(obj) -> None:
    """Print one JSON object on stdout (numpy scalars and arrays allowed)."""
    from .jsonio import json_default  # numpy: not for --help

    print(json.dumps(obj, default=json_default, sort_keys=False))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
