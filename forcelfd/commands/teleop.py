"""``forcelfd teleop``: teach by haptic teleoperation and record one session file.

Examples::

    forcelfd teleop --task ball-in-box --sim --demos 40 --out sessions/    # the paper's training set
    forcelfd teleop --task ball-in-box --demos 2 --realtime --out sessions/ # wall clock, devices in their own process
    forcelfd teleop --demos 2 --realtime --rt-priority 50 --cpu 1 --out sessions/  # SCHED_FIFO, pinned
    forcelfd teleop --demos 2 --realtime --in-process --out sessions/      # the nodes as threads of this process
    forcelfd teleop --demos 40 --random-demos 20 --out mixed/              # 20 from positions 1-10, 20 random
    forcelfd teleop --realtime --ft-bus socketcan:can0 --haptic-bus socketcan:can1 --payload box.json --out sessions/

The simulated default (no bus arguments) runs the simulated CAN nodes, the MuJoCo UR5 and
the scripted teacher on the fast simulated clock (with ``--realtime``, on the wall clock in a
process of their own, ``forcelfd.app.device_process``; ``--in-process`` keeps them in this one), after identifying the empty container
through the F/T node (``--payload FILE`` uses one identified before by ``forcelfd identify``;
with ``--ft-bus`` it is required).  ``--ft-bus`` / ``--haptic-bus`` point the
same drivers at hardware (python-can INTERFACE:CHANNEL); ``--arm ur-rtde --arm-bus HOST``
drives a UR arm (the MuJoCo UR5 by default; docs/hardware.md).  Ctrl-C or SIGTERM: force to zero, arm held,
session file closed cleanly, exit code 130 / 143.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import ConfigError
from . import add_bus_arguments, add_task_argument, add_wiring_arguments, check_wiring, hardware_given

HELP = "teach: run the 1 kHz haptic teleoperation loop and record sessions"

EPILOG = ("Hardware: --ft-bus and --haptic-bus take a python-can INTERFACE:CHANNEL (e.g. socketcan:can0) "
          "and need --realtime. The arm is the simulated UR5 (MuJoCo) unless --arm names a hardware one "
          "with --arm-bus (ur-rtde: a UR controller's address). One .mcap file per invocation; see docs/teleop.md and docs/session.md.")


def add_arguments(p) -> None:
    p.epilog = EPILOG
    add_task_argument(p, "task to demonstrate")
    p.add_argument("--sim", action="store_true",
                   help="simulated devices, world and teacher (the default when no bus is given)")
    p.add_argument("--demos", type=int, default=None,
                   help="demonstrations to record (default: the task's, the paper's sets: 40 for ball-in-box, 10 "
                        "starts x 4; 12 for pouring, 3 bottles x 4 drinks)")
    p.add_argument("--out", default="sessions", help="output folder or .mcap file (default sessions/)")
    p.add_argument("--realtime", action="store_true",
                   help="run on the wall clock (sleep+spin to each 1 ms deadline) instead of the fast simulated clock")
    add_bus_arguments(p)
    p.add_argument("--max-demo-s", type=float, default=20.0,
                   help="end a demonstration that has not succeeded after this many seconds (default 20)")
    p.add_argument("--random-demos", type=int, default=0,
                   help="ball-in-box: of --demos, the last N start from random positions (default 0: the "
                        "paper's ten positions only)")
    p.add_argument("--starts", default=None, metavar="X,Y;X,Y",
                   help="ball-in-box: of --demos, the last ones start with the ball at these points (m, box "
                        "frame, x towards the hole wall), e.g. where a policy failed: \"0.065,0.018;0.075,-0.075\"")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing session file (never one being recorded, nor the --payload file)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="PRIO",
                   help="with --realtime: ask for SCHED_FIFO at this priority (1-99)")
    p.add_argument("--cpu", type=int, default=None, help="with --realtime: pin the loop to this CPU")
    add_wiring_arguments(p)
    p.add_argument("--ik", choices=("auto", "python", "compiled"), default="auto",
                   help="the teleop step: compiled (forcelfd._ikstep, Pinocchio's C++), python, or auto (the "
                        "default: compiled with --realtime when built, python on the simulated clock, whose "
                        "sessions then stay as recorded; docs/teleop.md)")
    p.add_argument("--capture", metavar="DIR", default=None,
                   help="also log every frame on each device bus to DIR/ft.blf and DIR/haptic.blf, stamped with "
                        "the session's clock (python -m can.player replays them; docs/export.md)")
    p.add_argument("--live", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="serve a Foxglove live view of the loop on ws://127.0.0.1:PORT (default 8765; "
                        "foxglove-sdk; docs/live.md)")
    p.add_argument("--live-rate-hz", type=float, default=50.0, help="the live view's rate (default 50 Hz)")
    p.add_argument("--payload", metavar="FILE", default=None,
                   help="identified payload (forcelfd identify); default: identify the empty container in "
                        "simulation first (needed with --ft-bus)")


def parse_starts(text: str) -> tuple:
    """``"0.065,0.018;0.075,-0.075"`` -> ((0.065, 0.018), (0.075, -0.075)), m in the box frame."""
    try:
        out = tuple(tuple(float(v) for v in part.split(",")) for part in text.split(";") if part.strip())
    except ValueError:
        out = ()
    if not out or any(len(xy) != 2 for xy in out):
        raise ConfigError(f"--starts takes points X,Y in m separated by ';', like \"0.065,0.018;0.075,-0.075\"; "
                          f"got {text!r}")
    return out


def session_path(out: str, task: str, seed: int) -> Path:
    """``out`` as a file (``*.mcap``) or a folder holding ``TASK-seedSEED.mcap``."""
    path = Path(out)
    return path if path.suffix == ".mcap" else path / f"{task}-seed{seed}.mcap"


def run(args) -> int:
    from ..app.teach import MAX_DEMO_S, TeachConfig, TeachSession
    from ..task import training_schedule
    from ..cli import check_outputs, print_json
    from ..registry import get_task
    from ..session import OutputFile

    if args.demos is not None and args.demos < 1:
        raise ConfigError(f"--demos must be at least 1, got {args.demos}")
    hardware = hardware_given(args)
    if args.sim and hardware:
        raise ConfigError("--sim and --ft-bus/--haptic-bus/--arm-bus exclude each other: drop --sim to use hardware")
    check_wiring(args, hardware)
    if not 0 < args.max_demo_s <= MAX_DEMO_S:  # named as given (NaN fails too)
        raise ConfigError(f"--max-demo-s must be in (0, {MAX_DEMO_S:g}] s, got {args.max_demo_s}")
    n = args.demos or get_task(args.task).default_demos
    if not 0 <= args.random_demos <= n:
        raise ConfigError(f"--random-demos must be between 0 and the number of demos ({n}), got {args.random_demos}")
    starts = parse_starts(args.starts) if args.starts else ()
    if starts:  # the schedule's own count check, before anything is built
        training_schedule(n, [1], args.random_demos, starts)
    payload = None
    if args.payload is not None:
        from ..calibrate import load_payload

        # a bad file or another task's fails now, before the world is built
        payload = load_payload(args.payload).check(task=args.task, source=f"payload file {args.payload}")
    cfg = TeachConfig(task=args.task, realtime=args.realtime, ft_bus=args.ft_bus, haptic_bus=args.haptic_bus,
                      arm_bus=args.arm_bus, seed=args.seed, max_demo_s=args.max_demo_s, rt_priority=args.rt_priority, cpu=args.cpu,
                      payload=payload, random_demos=args.random_demos, starts=starts, ik=args.ik,
                      ft_device=args.ft_device, haptic_device=args.haptic_device, arm=args.arm,
                      capture=args.capture, capture_overwrite=args.overwrite, live=args.live,
                      live_rate_hz=args.live_rate_hz)
    path = session_path(args.out, args.task, args.seed)
    check_outputs([path], inputs=[args.payload], overwrite=args.overwrite)
    if args.capture is not None:
        capture = Path(args.capture)
        check_outputs([capture / "ft.blf", capture / "haptic.blf"], inputs=[args.payload, path],
                      overwrite=args.overwrite)
    reserved = OutputFile(path, overwrite=args.overwrite)  # a second recording of it fails now, not later
    if args.realtime and not cfg.ik_compiled:
        print("forcelfd teleop: note: the Python teleop step runs on the wall clock "
              + ("(--ik python)" if args.ik == "python" else "(forcelfd._ikstep is not built: reinstall with a C++ "
                 "compiler)") + "; its compute stage is about 1.5x the compiled one's (docs/teleop.md)",
              file=sys.stderr)
    try:
        if args.realtime and not (args.in_process or hardware):
            from ..app.device_process import ProcessTeachSession

            session = ProcessTeachSession(cfg, out=reserved)
        else:
            session = TeachSession(cfg, out=reserved)
    except BaseException:
        reserved.discard()  # nothing was recorded
        raise
    try:
        res = _record(session, n, quiet=args.json)
    finally:
        summary = session.close()
    res |= {"session": str(path), "records": summary["records"], "dropped": summary["dropped"],
            "teleop_step": cfg.ik_step}
    if getattr(session, "live", None) is not None:
        live = session.live
        res["live"] = {"port": live.port, "published": live.published, "dropped": live.dropped,
                       "skipped_slacks": live.skipped_slacks, "errors": live.errors}
    if getattr(session, "capture", None) is not None:
        res["capture"] = {"folder": str(cfg.capture), "frames": dict(session.capture.frames)}
    for note in res["notes"]:
        print(f"forcelfd teleop: note: {note}", file=sys.stderr)
    if args.json:
        print_json(res)
    else:
        print(f"{res['demos']} demonstrations ({res['successes']} successful), {res['records']} cycles in "
              f"{res['wall_s']} s ({res['speed_x_realtime']}x real time), {res['dropped']} dropped -> {path}")
    if res["stopped_by"] in ("SIGINT", "SIGTERM"):
        print(f"forcelfd teleop: stopped by {res['stopped_by']}: force zero, arm held, {path} closed cleanly",
              file=sys.stderr)
        return 130 if res["stopped_by"] == "SIGINT" else 143
    return 0


def _record(session, n: int, quiet: bool) -> dict:
    if quiet or not sys.stderr.isatty():
        return session.record(n, progress=_line_progress if not quiet else None)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("{task.fields[last]}"), transient=False) as bar:
        job = bar.add_task("demonstrations", total=n, last="")

        def progress(done, total, result):
            ok = "ok" if result["success"] else "failed"
            bar.update(job, completed=done, last=f"#{result['demo']} start {_start(result)} {ok} {result['duration_s']:.1f} s")

        return session.record(n, progress=progress)


def _start(result: dict) -> str:
    return str(result.get("initial_position", result.get("fill_level", "")))


def _line_progress(done: int, total: int, result: dict) -> None:
    ok = "ok" if result["success"] else "failed"
    print(f"demo {done}/{total}: start {_start(result)} {ok} in {result['duration_s']:.2f} s", file=sys.stderr, flush=True)
