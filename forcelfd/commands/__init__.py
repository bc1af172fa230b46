"""One module per CLI command (see ``forcelfd.cli``), each a thin argument parser over the
library (``forcelfd.app``, ``forcelfd.learn``, ...), and the options several share."""

from __future__ import annotations

DEFAULT_TASK = "ball-in-box"  # the paper's first task


def add_task_argument(p, what: str = "task") -> None:
    """``--task NAME``: one of the registered tasks (``forcelfd.registry.TASKS``)."""
    from ..registry import task_names

    p.add_argument("--task", default=DEFAULT_TASK, choices=task_names(), help=f"{what} (default {DEFAULT_TASK})")


def add_jobs_argument(p, default: int, what: str = "parallel trials") -> None:
    """``--jobs N``: a positive integer (parsed, so 0 or text is argparse's one line naming
    ``--jobs``)."""
    import argparse

    def jobs(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = 0
        if value < 1:
            raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
        return value

    p.add_argument("--jobs", type=jobs, default=default, help=f"{what} (default {default})")


def refuse_given(args, defaults: dict, why: str) -> None:
    """ConfigError for the first of ``defaults`` (argument name -> its default) that ``args``
    holds otherwise: ``--NAME {why}``.  For options that belong to another task, which would
    otherwise be ignored (demo, train)."""
    from ..errors import ConfigError

    for name, default in defaults.items():
        if getattr(args, name) != default:
            raise ConfigError(f"--{name.replace('_', '-')} {why}")


def add_stall_argument(p, default: float, flag: str = "--stall-s", what: str = "a trial") -> None:
    """``--stall-s S``: the stall rule's window, its default given by the command from its config
    (``forcelfd.app.replay.ReplayConfig.stall_s``, ``forcelfd.app.experiments.EvalConfig``)."""
    from ..task import STALL_Q_RAD

    told = f"default {default:g} s; 0: never" if default else "default 0: never"
    p.add_argument(flag, type=float, default=default,
                   help=f"end {what} as stalled when neither the scene nor any commanded joint ({STALL_Q_RAD:g} rad) moved "
                        f"for this long ({told}, as the paper's robot kept trying)")


def stall_window(args, flag: str = "--stall-s") -> float:
    """``--stall-s`` (or ``flag``), checked: a number of seconds >= 0."""
    import math

    from ..errors import ConfigError

    value = getattr(args, flag.lstrip("-").replace("-", "_"))
    if not 0 <= value < math.inf:
        raise ConfigError(f"{flag} must be a number of seconds >= 0 (0: never stall), got {value}")
    return float(value)


def add_device_arguments(p, kinds=("ft", "haptic", "arm")) -> None:
    """``--ft-device``, ``--haptic-device``, ``--arm``: the devices (of ``kinds``) by registered name."""
    from ..registry import ARMS, FT_SENSORS, HAPTIC_DEVICES

    if "ft" in kinds:
        p.add_argument("--ft-device", default="ati-netcanoem", choices=FT_SENSORS.names(),
                       help="the F/T sensor (default ati-netcanoem); simulated unless --ft-bus is given")
    if "haptic" in kinds:
        p.add_argument("--haptic-device", default="canopen-haptic", choices=HAPTIC_DEVICES.names(),
                       help="the haptic device (default canopen-haptic); simulated unless --haptic-bus is given")
    if "arm" in kinds:
        p.add_argument("--arm", default="sim-ur5", choices=ARMS.names(),
                       help="the arm (default sim-ur5, the MuJoCo UR5)")


def add_bus_arguments(p) -> None:
    """``--ft-bus``, ``--haptic-bus``, ``--arm-bus``: hardware devices by address (docs/hardware.md)."""
    p.add_argument("--ft-bus", metavar="IFACE:CHANNEL",
                   help="hardware F/T sensor bus, e.g. socketcan:can0 (with --ft-device ati-netft: the Net F/T's "
                        "HOST[:PORT], e.g. 192.168.1.1)")
    p.add_argument("--haptic-bus", metavar="IFACE:CHANNEL", help="hardware haptic device bus, e.g. socketcan:can1")
    add_device_arguments(p)
    p.add_argument("--arm-bus", metavar="HOST",
                   help="a hardware arm's address (--arm ur-rtde: the UR controller's); needs --realtime and --payload")


def hardware_given(args) -> bool:
    """Whether any hardware bus was named."""
    from ..app.teach import names_hardware

    return names_hardware(args)


def add_wiring_arguments(p, device_side: str = "the world, teacher and simulated CAN nodes") -> None:
    """``--device-process`` / ``--in-process`` (exclusive): where the simulated devices run on the
    wall clock, ``device_side`` saying what runs in the device process; checked by
    :func:`check_wiring`."""
    wiring = p.add_mutually_exclusive_group()
    wiring.add_argument("--device-process", action="store_true",
                        help=f"with --realtime and the simulated devices (the default there): {device_side} run in "
                             "their own process, as hardware is")
    wiring.add_argument("--in-process", action="store_true",
                        help="with --realtime and the simulated devices: the world and teacher in this process and "
                             "the simulated CAN nodes in its threads instead (slower: docs/teleop.md)")


def check_wiring(args, hardware: bool = False) -> None:
    """One line (ConfigError) for ``--device-process`` / ``--in-process`` without ``--realtime``
    or with hardware buses."""
    from ..errors import ConfigError

    for flag, given in (("--device-process", args.device_process), ("--in-process", args.in_process)):
        if given and (not args.realtime or hardware):
            raise ConfigError(f"{flag} is for --realtime with the simulated devices: drop the bus arguments, "
                              "or add --realtime")
