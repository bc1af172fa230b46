"""Bench section ``can``: one F/T poll and one haptic exchange on the python-can virtual bus,
with serviced nodes (simulated clock) and with nodes in their own thread (wall clock, like
hardware); the bare python-can round trip as the floor; struct codecs against cantools.
"""

from __future__ import annotations

import itertools
import time

import can
import numpy as np

from . import percentiles_us, time_per_call_us

_channels = itertools.count()


def run(seed: int, quick: bool) -> dict:
    n = 300 if quick else 3000
    repeat = 3 if quick else 5
    rng = np.random.default_rng(seed)
    serviced = _serviced(n, repeat)
    threaded = _threaded(n)
    floor = _raw_roundtrip(n, repeat)
    out = {
        "n_calls": n,
        "serviced": serviced,
        "threaded": threaded,
        "python_can_floor": floor,
        "ratios": {
            "threaded_over_serviced_ft_poll": _ratio(threaded["ft_poll"]["p50"], serviced["ft_poll"]["median_us"]),
            "threaded_over_serviced_haptic": _ratio(threaded["haptic_exchange"]["p50"], serviced["haptic_exchange"]["median_us"]),
            "serviced_ft_poll_over_bare_python_can": _ratio(serviced["ft_poll"]["median_us"], floor["median_us"]),
        },
        "codec": _codecs(rng, 1000 if quick else 5000, repeat),
    }
    from ..devices.budget import budget

    cfg = budget()["configurations"]
    out["bus_budget_worst_load"] = {"separate_ft": cfg["separate"]["buses"]["ft"]["load_worst"],
                                    "separate_haptic": cfg["separate"]["buses"]["haptic"]["load_worst"],
                                    "shared": cfg["shared"]["buses"]["shared"]["load_worst"]}
    return out


def _ratio(a, b):
    return round(a / b, 3) if a and b else None


def _pair(threaded: bool):
    """F/T and haptic drivers connected to simulated nodes on fresh virtual channels."""
    from ..devices import ATIFTConfig, ATIFTDriver, HapticConfig, HapticDriver, SimFTNode, SimHapticNode
    from ..devices.sim_nodes import serviced_ft, serviced_haptic

    k = next(_channels)
    if threaded:
        nodes = [SimFTNode(can.Bus(interface="virtual", channel=f"bench_ft_t{k}")).start(),
                 SimHapticNode(can.Bus(interface="virtual", channel=f"bench_h_t{k}")).start()]
        ft = ATIFTDriver(ATIFTConfig(bus=f"virtual:bench_ft_t{k}"))
        hp = HapticDriver(HapticConfig(bus=f"virtual:bench_h_t{k}"))
        buses = []
    else:
        (fb, fn), (hb, hn) = serviced_ft(f"bench_ft_s{k}"), serviced_haptic(f"bench_h_s{k}")
        nodes, buses = [fn, hn], [fb, hb]
        ft, hp = ATIFTDriver(bus=fb), HapticDriver(bus=hb)
    ft.connect()
    hp.connect()

    def close():
        ft.disconnect()
        hp.disconnect()
        for b in buses:
            b.shutdown()
        for node in nodes:
            node.close()

    return ft, hp, close


def _serviced(n: int, repeat: int) -> dict:
    ft, hp, close = _pair(threaded=False)
    zero = np.zeros(6)
    try:
        res = {
            "ft_poll": time_per_call_us(ft.read, n, repeat),
            "haptic_exchange": time_per_call_us(lambda: (hp.read(), hp.send_force(zero)), n, repeat),
            "ft_poll_plus_haptic_exchange": time_per_call_us(lambda: (ft.read(), hp.read(), hp.send_force(zero)), n, repeat),
            "stale": ft.stats.stale + hp.stats.stale,
        }
    finally:
        close()
    return res


def _latencies(fn, n: int) -> list[int]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        out.append(time.perf_counter_ns() - t0)
    return out


def _threaded(n: int) -> dict:
    ft, hp, close = _pair(threaded=True)
    zero = np.zeros(6)
    try:
        ft_lat = _latencies(ft.read, n)
        hp_lat = _latencies(lambda: (hp.read(), hp.send_force(zero)), n)
        res = {
            "ft_poll": percentiles_us(ft_lat) | {"stale": ft.stats.stale, "of": ft.stats.requests},
            "haptic_exchange": percentiles_us(hp_lat) | {"stale": hp.stats.stale, "of": hp.stats.requests},
            "reply_timeout_us": ft.config.reply_timeout_s * 1e6,
        }
    finally:
        close()
    return res


def _raw_roundtrip(n: int, repeat: int) -> dict:
    """A request and two replies with python-can alone, all in one thread: the floor."""
    k = next(_channels)
    host, dev = (can.Bus(interface="virtual", channel=f"bench_raw{k}") for _ in range(2))
    req = can.Message(arbitration_id=0x200, data=b"", is_extended_id=False)
    a = can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False)
    b = can.Message(arbitration_id=0x201, data=bytes(6), is_extended_id=False)

    def once():
        host.send(req)
        dev.recv(0)
        dev.send(a)
        dev.send(b)
        host.recv(0)
        host.recv(0)

    try:
        return time_per_call_us(once, n, repeat)
    finally:
        host.shutdown()
        dev.shutdown()


def _codecs(rng, n: int, repeat: int) -> dict:
    """Per message on the 1 kHz path: our struct codec against cantools, encode and decode."""
    from ..devices import ati, dbc, haptic

    a, b = ati.encode_gauges(0x0000, [int(x) for x in rng.integers(-30000, 30000, 6)])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.linalg.det(R)
    p = rng.uniform(-0.1, 0.1, 3)
    w = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-0.1, 0.1, 3)])
    tp1, tp2, rp1 = haptic.encode_position(p, 1, 1), haptic.encode_orientation(R, 9), haptic.encode_wrench(w, 3)
    ga, gb = dbc.message("ati_ft", "FT_Gauges_A"), dbc.message("ati_ft", "FT_Gauges_B")
    m1, m2, m3 = (dbc.message("haptic", x) for x in ("TPDO1_Position", "TPDO2_Orientation", "RPDO1_Wrench"))
    rp1_values = m3.decode(rp1)
    cases = {
        "ft_gauges_decode": (lambda: ati.decode_gauges(a, b), lambda: (ga.decode(a), gb.decode(b))),
        "tpdo1_decode": (lambda: haptic.decode_position(tp1), lambda: m1.decode(tp1)),
        "tpdo2_decode": (lambda: haptic.decode_orientation(tp2), lambda: m2.decode(tp2)),
        "rpdo1_encode": (lambda: haptic.encode_wrench(w, 3), lambda: m3.encode(rp1_values)),
        "rpdo1_decode": (lambda: haptic.decode_wrench(rp1), lambda: m3.decode(rp1)),
    }
    out = {}
    for name, (ours, theirs) in cases.items():
        s, c = time_per_call_us(ours, n, repeat), time_per_call_us(theirs, n, repeat)
        out[name] = {"struct_us": s["median_us"], "cantools_us": c["median_us"],
                     "cantools_over_struct": _ratio(c["median_us"], s["median_us"])}
    return out
