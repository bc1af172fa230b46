"""``forcelfd bench``: run benchmark sections, print one JSON object."""

from __future__ import annotations

from ..errors import ConfigError

HELP = "run benchmarks and print their figures as JSON"


def add_arguments(p) -> None:
    from .. import bench

    p.add_argument(
        "sections",
        nargs="*",
        metavar="SECTION",
        help=f"sections to run (default: all available: {', '.join(bench.available())})",
    )
    p.add_argument("--quick", action="store_true", help="fewer repetitions (for smoke runs; figures are noisier)")


def run(args) -> int:
    from .. import bench
    from ..cli import print_json

    avail = bench.available()
    sections = args.sections or avail
    unknown = [s for s in sections if s not in avail]
    if unknown:
        raise ConfigError(f"unknown bench section(s) {', '.join(unknown)}; choose from {', '.join(avail)}")
    print_json(bench.run(sections, seed=args.seed, quick=args.quick))
    return 0
