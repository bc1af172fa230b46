"""``forcelfd identify``: identify the empty container before teaching and write a payload file.

Examples::

    forcelfd identify --task ball-in-box --sim --out payload.json          # still poses (the paper's)
    forcelfd identify --task pouring --mode dynamic --out bottle.json --json
    forcelfd teleop --task ball-in-box --payload payload.json --out sessions/
    forcelfd identify --ft-device ati-netft --ft-bus 192.168.1.1 --arm sim-ur5 --out box.json  # the lab's sensor
    forcelfd identify --ft-bus socketcan:can0 --out box.json            # a NETCANOEM on can0
    forcelfd identify --ft-device ati-netft --ft-bus 192.168.1.1 --arm ur-rtde --arm-bus 192.168.1.10 \
        --out box.json                                                 # the lab's sensor on a UR arm

The simulated default takes the ball out of the box (pours the bottle empty), lifts the
container clear of the scene and holds it still in several orientations, reading the wrench
through the simulated CAN F/T node and the ATI driver on the simulated clock; ``--mode
dynamic`` adds an exciting motion and identifies the inertia too.  It prints the mass, centre
of mass, bias, residual, condition number and, in simulation, the error against the world's
true payload.  ``--ft-bus`` (with ``--ft-device``) identifies with a hardware sensor, opened
through the device registry as ``forcelfd teleop`` opens it, on the wall clock, and ``--arm``
names the arm (``forcelfd.app.identify``; docs/hardware.md).  See docs/payload.md,
"Identifying a payload in the lab".
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from . import add_device_arguments, add_task_argument

HELP = "identify the empty container's payload (mass, centre of mass, sensor bias) and write a payload file"


def add_arguments(p) -> None:
    p.epilog = ("By default the arm is the simulated UR5 and the F/T sensor the simulated NETCANOEM node. "
                "--ft-bus identifies with a hardware sensor (--ft-device names it) on the wall clock. The file "
                "is what forcelfd teleop --payload FILE uses (without it, teleop identifies in simulation by "
                "itself). See docs/hardware.md.")
    add_task_argument(p, "whose container: the box without its ball, the empty bottle, ...")
    p.add_argument("--sim", action="store_true",
                   help="simulated devices and world (the default when no --ft-bus is given)")
    p.add_argument("--ft-bus", metavar="BUS",
                   help="the hardware F/T sensor's bus: a python-can INTERFACE:CHANNEL (ati-netcanoem, e.g. "
                        "socketcan:can0) or a Net F/T's HOST[:PORT] (ati-netft, e.g. 192.168.1.1)")
    add_device_arguments(p, kinds=("ft", "arm"))
    p.add_argument("--arm-bus", metavar="HOST",
                   help="with --ft-bus: the hardware arm's address (--arm ur-rtde: the UR controller's)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="PRIO",
                   help="with --ft-bus: ask for SCHED_FIFO at this priority (1-99)")
    p.add_argument("--cpu", type=int, default=None, help="with --ft-bus: pin the loop to this CPU")
    p.add_argument("--mode", choices=("static", "dynamic"), default="static",
                   help="static: still poses, mass and centre of mass (the paper's); dynamic: also an exciting "
                        "motion, all 10 inertial parameters (default static)")
    p.add_argument("--poses", type=int, default=6, help="still poses, the lifted start and tilted ones (default 6)")
    p.add_argument("--tilt", type=float, default=0.35, metavar="RAD",
                   help="how far the poses tilt the sensor from the start, rad (default 0.35)")
    p.add_argument("--out", default="payload.json", help="payload file to write (default payload.json)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing payload file")


def run(args) -> int:
    from ..calibrate import IdentifyConfig
    from ..app.teach import TeachConfig, TeachSession
    from ..cli import check_outputs, print_json
    from ..session import OutputFile

    out = Path(args.out)
    if args.sim and args.ft_bus:
        raise ConfigError("--sim and --ft-bus exclude each other: drop --sim to identify with the hardware sensor")
    if args.ft_bus is None and args.arm_bus is not None:
        raise ConfigError("--arm-bus moves a hardware arm: identify with the sensor it carries (add --ft-bus)")
    if args.ft_bus is None and (args.rt_priority is not None or args.cpu is not None):
        raise ConfigError("--rt-priority and --cpu are for the wall clock of a hardware sensor: add --ft-bus")
    check_outputs([out], overwrite=args.overwrite)
    config = IdentifyConfig(mode=args.mode, n_poses=args.poses, tilt_rad=args.tilt)
    if args.ft_bus is not None:  # the lab's sensor (and --arm), on the wall clock
        from ..app.identify import DeviceIdentify, DeviceIdentifyConfig

        hw = DeviceIdentifyConfig(ft_bus=args.ft_bus, task=args.task, ft_device=args.ft_device, arm=args.arm,
                                  arm_bus=args.arm_bus, seed=args.seed, identify=config, rt_priority=args.rt_priority, cpu=args.cpu)

        def identify():
            with DeviceIdentify(hw) as session:
                return session.run()
    else:  # the simulated default
        sim = TeachConfig(task=args.task, seed=args.seed, identify=config, ft_device=args.ft_device, arm=args.arm)

        def identify():
            with TeachSession(sim, out=None) as session:
                return session.identified
    with OutputFile(out, overwrite=args.overwrite, error=ConfigError) as reserved:  # a second identify fails now
        identified = identify()
        identified.save(reserved.part)
    for note in identified.summary.get("notes", ()):
        print(f"forcelfd identify: note: {note}", file=sys.stderr)
    report = _report(identified.summary, identified.params, out)
    if args.json:
        print_json(report)
    else:
        _print(report)
    return 0


def _report(summary: dict, params, out: Path) -> dict:
    keep = ("task", "mode", "seed", "condition_number", "residual_rms", "window_noise_rms", "poses",
            "motion_samples", "duration_s", "physically_consistent", "truth", "devices")
    return {"payload": str(out), "mass_kg": params.mass_kg, "com_sensor_m": params.com_sensor_m.tolist(),
            "bias": params.bias.tolist(), **{k: summary.get(k) for k in keep}}


def _print(r: dict) -> None:
    mm = np.asarray(r["com_sensor_m"]) * 1e3
    motion = f" and {r['motion_samples']} motion samples" if r["motion_samples"] else ""
    print(f"{r['task']} container, {r['mode']} identification ({len(r['poses'])} still poses{motion}, "
          f"{r['duration_s']:.2f} s on the loop clock) -> {r['payload']}")
    print(f"  mass {r['mass_kg'] * 1e3:.2f} g, centre of mass [{mm[0]:.2f}, {mm[1]:.2f}, {mm[2]:.2f}] mm "
          "(sensor frame)")
    print(f"  bias F [{_fmt(r['bias'][:3], 4)}] N, T [{_fmt(r['bias'][3:], 5)}] N m")
    print(f"  residual F [{_fmt(r['residual_rms'][:3], 4)}] N, T [{_fmt(r['residual_rms'][3:], 5)}] N m; "
          f"condition number {r['condition_number']:.2f}")
    d = r.get("devices")
    if d:
        print(f"  F/T sensor {d['ft']['name']} ({d['ft'].get('bus', '')}), arm {d['arm']['name']}, wall clock")
    t = r.get("truth")
    if t:
        err = np.asarray(t["com_error_m"]) * 1e3
        print(f"  against the simulation's true payload ({t['mass_kg'] * 1e3:.2f} g): "
              f"mass {t['mass_error_kg'] * 1e3:+.3f} g ({t['mass_error_pct']:+.3f} %), "
              f"centre of mass [{_fmt(err, 3)}] mm (|e| {t['com_error_norm_m'] * 1e3:.3f} mm), "
              f"bias F [{_fmt(t['bias_error'][:3], 4)}] N")
    sys.stdout.flush()


def _fmt(values, decimals: int) -> str:
    return ", ".join(f"{v:+.{decimals}f}" for v in values)
