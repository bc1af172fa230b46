"""``forcelfd bus-budget``: CAN bus load of one control cycle, per bus and configuration.

    forcelfd bus-budget                       # separate buses (the default), table
    forcelfd bus-budget --config shared --json
    forcelfd bus-budget --rate-hz 1000 --bitrate 1000000 --ceiling 0.5

The frame list comes from the DBC files and the protocols' cycle (F/T: request and two
replies; haptic: SYNC, TPDO1, TPDO2, RPDO1, heartbeat every ``--heartbeat-ms``).  Exit code
0 when the chosen configuration keeps every bus at or under the ceiling (worst-case bit
stuffing), 1 otherwise.
"""

from __future__ import annotations

import sys

HELP = "CAN bus load of one 1 kHz cycle"


def add_arguments(p) -> None:
    p.add_argument("--config", choices=("separate", "shared"), default="separate",
                   help="configuration to check: F/T sensor and haptic device on separate buses (default) or one shared bus")
    p.add_argument("--rate-hz", type=float, default=1000.0, help="control cycle rate in Hz (default 1000)")
    p.add_argument("--bitrate", type=int, default=1_000_000, help="classic CAN bitrate in bit/s (default 1000000)")
    p.add_argument("--ceiling", type=float, default=0.5, help="highest acceptable worst-case load per bus (default 0.5)")
    p.add_argument("--heartbeat-ms", type=float, default=100.0, help="haptic heartbeat period in ms (default 100)")


def run(args) -> int:
    from ..cli import print_json
    from ..devices.budget import budget

    res = budget(rate_hz=args.rate_hz, bitrate=args.bitrate, ceiling=args.ceiling, heartbeat_s=args.heartbeat_ms / 1000.0)
    res["chosen"] = args.config
    ok = res["configurations"][args.config]["ok"]
    if args.json:
        print_json(res)
    else:
        _print_table(res)
    if not ok:
        print(f"forcelfd bus-budget: the {args.config} configuration exceeds the {args.ceiling:.0%} ceiling "
              f"({res['configurations'][args.config]['max_load_worst']:.1%}); use separate buses or a lower rate",
              file=sys.stderr)
    return 0 if ok else 1


def _print_table(res: dict) -> None:
    print(f"CAN bus budget: {res['rate_hz']:g} Hz cycle on {res['bitrate'] / 1e6:g} Mbit/s classic CAN, "
          f"ceiling {res['ceiling']:.0%} (worst-case stuffing)")
    for name, cfg in res["configurations"].items():
        mark = "chosen" if name == res["chosen"] else "      "
        print(f"\n[{mark}] {name}: {'OK' if cfg['ok'] else 'OVER'} (max load {cfg['max_load_worst']:.1%})")
        for bus, b in cfg["buses"].items():
            print(f"  bus {bus}: {b['frames_per_cycle']:g} frames/cycle, {b['bits_per_cycle_nominal']:g} bits nominal, "
                  f"{b['bits_per_cycle_worst']:g} worst -> load {b['load_nominal']:.1%} nominal, {b['load_worst']:.1%} worst")
            for f in b["frames"]:
                print(f"    {f['id']} {f['message']:<18} DLC {f['dlc']}  x{f['per_cycle']:g}/cycle  "
                      f"{f['bits_nominal']} bits nominal, {f['bits_worst']} worst")
        if cfg.get("id_conflicts"):
            print(f"  ID conflicts on the shared bus: {', '.join(cfg['id_conflicts'])}")
