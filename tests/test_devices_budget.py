"""Bus budget: frame bits against a bit-level CAN frame model, loads from the DBC, the command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcelfd import cli
from forcelfd.devices import ati, budget, dbc, haptic


# --- an independent bit-level model of a classic CAN base frame (test reference) -------------
def _crc15(bits) -> int:
    crc = 0
    for b in bits:
        nxt = b ^ (crc >> 14 & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def _bits(value: int, n: int) -> list[int]:
    return [value >> (n - 1 - i) & 1 for i in range(n)]


def stuffed_frame_bits(arbitration_id: int, data: bytes) -> int:
    """Bits on the wire of a data frame: SOF..CRC stuffed, then CRC delimiter, ACK, EOF, IFS."""
    head = [0] + _bits(arbitration_id, 11) + [0, 0, 0] + _bits(len(data), 4)
    for byte in data:
        head += _bits(byte, 8)
    head += _bits(_crc15(head), 15)
    stuff, run, last = 0, 0, None
    for b in head:
        run = run + 1 if b == last else 1
        last = b
        if run == 5:  # a complementary stuff bit, which starts the next run
            stuff += 1
            last, run = 1 - b, 1
    return len(head) + stuff + 1 + 2 + 7 + 3


def test_frame_bits_match_facts_and_bound_a_bit_level_model(rng):
    assert (budget.frame_bits(8, False), budget.frame_bits(8, True)) == (111, 135)  # FACTS.md
    for dlc in range(9):
        nominal, worst = budget.frame_bits(dlc, False), budget.frame_bits(dlc, True)
        lengths = [stuffed_frame_bits(int(rng.integers(0x800)), rng.bytes(dlc)) for _ in range(300)]
        assert nominal <= min(lengths) and max(lengths) <= worst
        # Long runs of equal bits come at least half way to the bound (it is not loose).
        runs = max(stuffed_frame_bits(aid, bytes([b] * dlc)) for aid in (0, 0x7FF, 0x00F, 0x780) for b in (0, 0xFF, 0x0F, 0xF0))
        assert runs - nominal >= 0.5 * (worst - nominal)
    with pytest.raises(Exception, match="DLC must be 0-8"):
        budget.frame_bits(9)


def test_protocol_frames_on_the_wire_stay_within_their_budget(rng):
    for _ in range(200):
        a, b = ati.encode_gauges(int(rng.integers(1 << 16)), [int(x) for x in rng.integers(-32768, 32768, 6)])
        w = haptic.encode_wrench(rng.normal(size=6), 3)
        for aid, data in ((0x200, b""), (0x200, a), (0x201, b), (0x210, w), (0x080, b"\x07")):
            assert stuffed_frame_bits(aid, data) <= budget.frame_bits(len(data))


def test_loads_come_from_the_dbc_lengths_and_the_ceiling_decides():
    res = budget.budget(rate_hz=1000, bitrate=1_000_000, ceiling=0.5, heartbeat_s=0.1)
    sep, shared = res["configurations"]["separate"], res["configurations"]["shared"]
    lengths = {m.name: m.length for name in ("ati_ft", "haptic") for m in dbc.load(name).messages}
    ft_bits = sum(budget.frame_bits(lengths[n]) for n in budget.FT_CYCLE)
    hp_bits = sum(budget.frame_bits(lengths[n]) for n in budget.HAPTIC_CYCLE) + budget.frame_bits(lengths["Heartbeat"]) / 100
    assert sep["buses"]["ft"]["load_worst"] == pytest.approx(ft_bits * 1000 / 1e6, abs=1e-4)
    assert sep["buses"]["haptic"]["load_worst"] == pytest.approx(hp_bits * 1000 / 1e6, abs=1e-4)
    assert shared["buses"]["shared"]["load_worst"] == pytest.approx((ft_bits + hp_bits) * 1000 / 1e6, abs=1e-4)
    assert sep["ok"] and max(b["load_worst"] for b in sep["buses"].values()) <= 0.5
    assert not shared["ok"] and shared["max_load_worst"] > 0.5 and shared["id_conflicts"] == []
    assert budget.budget(rate_hz=500)["configurations"]["shared"]["ok"]


def test_shared_bus_id_conflicts_are_found():
    assert budget.id_conflicts(0x20, 0x10) == []
    assert budget.id_conflicts(0x21, 0x10) == ["0x210"]  # F/T 0x210-0x21F holds the RPDO of node 0x10
    assert not budget.budget(ft_base_id=0x21, rate_hz=100)["configurations"]["shared"]["ok"]


def test_bus_budget_command(capsys):
    assert cli.main(["bus-budget", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["chosen"] == "separate" and res["configurations"]["separate"]["ok"]
    assert cli.main(["bus-budget", "--config", "shared"]) == 1
    out, err = capsys.readouterr()
    assert "OVER" in out and err.count("\n") == 1 and "exceeds the 50% ceiling" in err
    assert cli.main(["bus-budget", "--ceiling", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("forcelfd bus-budget: error:") and err.count("\n") == 1
    assert np.isfinite(res["configurations"]["shared"]["max_load_worst"])
