"""``forcelfd export SESSIONS --format FORMAT --out DIR``: sessions as files other tools read.

Formats (docs/export.md): ``parquet`` and ``csv`` (a table per session, a row per cycle
record, and a JSON sidecar with metadata, demonstrations and events), ``lerobot`` (a LeRobot
v3.0 dataset: one episode per demonstration) and ``ros2`` (an MCAP per session that ROS 2
tools open: standard messages, CDR-encoded, epoch times).

Examples::

    forcelfd export sessions/ --format lerobot --out datasets/ball-in-box
    forcelfd export sessions/ball-in-box-seed0.mcap --format csv --out csv/ --json
    forcelfd export sessions/ --format ros2 --out ros2/
"""

from __future__ import annotations

HELP = "write sessions as Parquet, CSV, a LeRobot dataset or ROS 2 MCAP"


def add_arguments(p) -> None:
    from ..export import FORMATS

    p.add_argument("sessions", nargs="+", metavar="SESSIONS", help="session files (.mcap) or folders of them")
    p.add_argument("--format", required=True, choices=FORMATS, help="what to write")
    p.add_argument("--out", required=True, help="output folder (created; must be new or empty unless --overwrite)")
    p.add_argument("--action", default=None,
                   help="lerobot: the cycle field exported as 'action' (default: the task's, dq_cmd or q_cmd)")
    p.add_argument("--rate-hz", type=float, default=None,
                   help="lerobot and ros2: keep every n-th record, n = the recording rate / RATE_HZ (default: every "
                        "record; lerobot: a whole number of Hz, e.g. 50)")
    p.add_argument("--overwrite", action="store_true", help="write into a folder that holds files, replacing "
                   "those of the same names")


def run(args) -> int:
    import sys

    from ..cli import check_outputs, print_json
    from ..dataset import session_files
    from ..export import ExportConfig, export

    config = ExportConfig(args.format, action=args.action, overwrite=args.overwrite, rate_hz=args.rate_hz)
    files, notes = session_files(args.sessions)
    check_outputs([args.out], inputs=files, overwrite=args.overwrite)
    for n in notes:
        print(f"forcelfd export: note: {n}", file=sys.stderr)
    if config.format == "ros2":
        from ..ros2 import export_ros2

        summary = export_ros2(files, args.out, overwrite=config.overwrite, rate_hz=config.rate_hz)
    else:
        summary = export(files, args.out, config)
    for w in summary.get("warnings", []):
        print(f"forcelfd export: warning: {w}", file=sys.stderr)
    if args.json:
        print_json(summary)
    else:
        what = (f"{summary['episodes']} episodes, {summary['frames']} frames at {summary['fps']} Hz"
                if args.format == "lerobot" else f"{len(summary['sessions'])} session(s)")
        print(f"exported {what} to {summary['out']} ({len(summary['files'])} files, {args.format})")
    return 0
