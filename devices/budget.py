"""CAN bus load of one control cycle, from the DBC frame lengths and each protocol's cycle.

Classic CAN, 11-bit ID: a frame with ``n`` data bytes is ``47 + 8 n`` bits unstuffed,
interframe space included; the stuff bits (one after five equal bits, over the 34 + 8 n
bits from start-of-frame to the end of the CRC) add at most ``floor((34 + 8 n - 1) / 4)``.
The load of a bus is (bits of one cycle) x (cycle rate) / bitrate, with the worst case as
the figure to keep under the ceiling.
"""

from __future__ import annotations

import math

from dataclasses import dataclass

from forcelfd.errors import ConfigError

from . import ati, dbc, haptic

# Which DBC messages cross the bus once per cycle: the protocol, not the DBC, says so.
FT_CYCLE = ("FT_ReqGauges", "FT_Gauges_A", "FT_Gauges_B")
HAPTIC_CYCLE = ("SYNC", "TPDO1_Position", "TPDO2_Orientation", "RPDO1_Wrench")


def frame_bits(dlc: int, worst_case: bool = True) -> int:
    """Bits on the wire of one classic CAN frame with an 11-bit ID and ``dlc`` data bytes."""
    if not 0 <= dlc <= 8:
        raise ConfigError(f"classic CAN DLC must be 0-8, got {dlc}")
    bits = 47 + 8 * dlc
    return bits + (34 + 8 * dlc - 1) // 4 if worst_case else bits


@dataclass(frozen=True)
class CycleFrame:
    """One message of a cycle: ``per_cycle`` times per cycle (below 1 for slower periodic ones)."""

    device: str
    message: str
    arbitration_id: int
    dlc: int
    per_cycle: float

    def as_dict(self) -> dict:
        return {"device": self.device, "message": self.message, "id": f"0x{self.arbitration_id:03X}",
                "dlc": self.dlc, "per_cycle": self.per_cycle, "bits_nominal": frame_bits(self.dlc, False),
                "bits_worst": frame_bits(self.dlc, True)}


def ft_frames() -> list[CycleFrame]:
    db = dbc.load("ati_ft")
    return [CycleFrame("ft", name, db.get_message_by_name(name).frame_id, db.get_message_by_name(name).length, 1.0)
            for name in FT_CYCLE]


def haptic_frames(rate_hz: float, heartbeat_s: float) -> list[CycleFrame]:
    db = dbc.load("haptic")
    frames = [CycleFrame("haptic", name, db.get_message_by_name(name).frame_id, db.get_message_by_name(name).length, 1.0)
              for name in HAPTIC_CYCLE]
    hb = db.get_message_by_name("Heartbeat")
    frames.append(CycleFrame("haptic", "Heartbeat", hb.frame_id, hb.length, 1.0 / (heartbeat_s * rate_hz)))
    return frames


def bus_load(frames: list[CycleFrame], rate_hz: float, bitrate: int) -> dict:
    """Figures of one bus carrying ``frames`` every cycle."""
    nominal = sum(f.per_cycle * frame_bits(f.dlc, False) for f in frames)
    worst = sum(f.per_cycle * frame_bits(f.dlc, True) for f in frames)
    return {
        "frames": [f.as_dict() for f in frames],
        "frames_per_cycle": round(sum(f.per_cycle for f in frames), 4),
        "bits_per_cycle_nominal": round(nominal, 2),
        "bits_per_cycle_worst": round(worst, 2),
        "load_nominal": round(nominal * rate_hz / bitrate, 4),
        "load_worst": round(worst * rate_hz / bitrate, 4),
    }


def id_conflicts(ft_base_id: int, haptic_node_id: int) -> list[str]:
    """IDs both protocols would use on one shared bus (must be empty to share it)."""
    ft_ids = {ati.can_id(ft_base_id, op) for op in set(ati.REPLY_DLC) | set(ati.REQUEST_DLC)}
    h_ids = set(haptic.cob_ids(haptic_node_id).values()) | {haptic.COB_NMT, haptic.COB_SYNC}
    return [f"0x{i:03X}" for i in sorted(ft_ids & h_ids)]


def budget(rate_hz: float = 1000.0, bitrate: int = 1_000_000, ceiling: float = 0.5, heartbeat_s: float = 0.1,
           ft_base_id: int = ati.DBC_BASE_ID, haptic_node_id: int = haptic.DBC_NODE_ID) -> dict:
    """Both configurations (separate buses, one shared bus) and whether each bus keeps under
    ``ceiling`` in the worst case."""
    # each named with its value (NaN too: every comparison refuses it)
    for what, v in (("the rate (Hz)", rate_hz), ("the bitrate (bit/s)", bitrate), ("the heartbeat period (s)", heartbeat_s)):
        if not 0 < v < math.inf:
            raise ConfigError(f"{what} must be a finite number > 0, got {v}")
    if not 0 < ceiling <= 1:
        raise ConfigError(f"the ceiling must be in (0, 1], got {ceiling}")
    ft, hp = ft_frames(), haptic_frames(rate_hz, heartbeat_s)
    separate = {"ft": bus_load(ft, rate_hz, bitrate), "haptic": bus_load(hp, rate_hz, bitrate)}
    shared = {"shared": bus_load(ft + hp, rate_hz, bitrate)}
    conflicts = id_conflicts(ft_base_id, haptic_node_id)
    configs = {}
    for name, buses in (("separate", separate), ("shared", shared)):
        ok = all(b["load_worst"] <= ceiling for b in buses.values())
        if name == "shared" and conflicts:
            ok = False
        configs[name] = {"buses": buses, "max_load_worst": max(b["load_worst"] for b in buses.values()), "ok": ok}
    configs["shared"]["id_conflicts"] = conflicts
    return {"rate_hz": rate_hz, "bitrate": bitrate, "ceiling": ceiling, "heartbeat_s": heartbeat_s,
            "configurations": configs}
