"""Fuzzing the drivers with random frames: nothing unexpected escapes, every frame is
counted, good replies around bad frames still decode.

Most frames go straight into the driver's frame path (``CanDriver.offer``, exactly as the
receive loop calls it, stopping at the first complete reply set); a smaller share crosses a
python-can virtual bus from a rogue node; hypothesis adds a property test.
"""

from __future__ import annotations

import itertools

import can
import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

from forcelfd.devices import ATIFTConfig, ATIFTDriver, HapticDriver, SimFTNode, SimHapticNode, ati, haptic
from forcelfd.devices.bus import CAN_ERR_BUSOFF, CAN_ERR_PROT, ServicedBus
from forcelfd.devices.driver_base import Exchange

N_DIRECT = 100_000  # random frames per driver through the frame path
N_BUS_CYCLES = 1500  # cycles on the virtual bus, about 3 random frames each

FT_BASE, NODE = ati.DBC_BASE_ID, haptic.DBC_NODE_ID
FT_A, FT_B = ati.can_id(FT_BASE, 0), ati.can_id(FT_BASE, 1)
H = haptic.cob_ids(NODE)
_channels = itertools.count()


def random_frames(rng, n: int, own_ids: list[int], reply_ids: list[int]) -> list[can.Message]:
    """Uniform 11-bit IDs, IDs of the device's space, reply IDs, extended IDs, error frames
    (protocol error, some with bus-off) and remote frames; random DLC and bytes."""
    kind = rng.choice(6, size=n, p=[0.3, 0.3, 0.2, 0.05, 0.1, 0.05])
    dlc = rng.integers(0, 9, size=n)
    ids = {0: rng.integers(0, 0x800, n), 1: rng.choice(own_ids, n), 2: rng.choice(reply_ids, n),
           3: rng.integers(0, 1 << 29, n), 4: rng.choice([CAN_ERR_PROT, CAN_ERR_PROT | CAN_ERR_BUSOFF], n),
           5: rng.integers(0, 0x800, n)}
    payload = rng.bytes(8 * n)
    out = []
    for i in range(n):
        k, d = int(kind[i]), int(dlc[i])
        out.append(can.Message(arbitration_id=int(ids[k][i]), is_extended_id=k == 3, is_error_frame=k == 4,
                               is_remote_frame=k == 5, dlc=d, data=b"" if k == 5 else payload[8 * i: 8 * i + d]))
    return out


def balanced(drv) -> bool:
    s = drv.stats
    return drv.frames_in == drv.frames_used + s.bad_frames + s.unknown_frames + s.error_frames + drv.foreign_frames + drv.async_frames


def feed(drv, frames, expected, context=None):
    """The receive loop of CanDriver._exchange without a bus: offer in order, stop at the
    first complete reply set; what is left is drained (offered outside an exchange)."""
    ex = Exchange(dict(expected), context=context)
    rest = []
    for i, m in enumerate(frames):
        drv.offer(m, ex)
        if ex.complete:
            rest = frames[i + 1:]
            break
    for m in rest:
        drv.offer(m, None)
    return ex


def _forged(m: can.Message, expected: dict) -> bool:
    return (not m.is_error_frame and not m.is_extended_id and not m.is_remote_frame
            and expected.get(m.arbitration_id) == m.dlc)


def _ft_pool(rng, n=256):
    """Good reply pairs: (status, gauges, frames)."""
    pool = []
    for _ in range(n):
        status, g = int(rng.integers(0, 1 << 16)), tuple(int(x) for x in rng.integers(-32768, 32768, 6))
        a, b = ati.encode_gauges(status, g)
        pool.append(((status, g), [can.Message(arbitration_id=FT_A, data=a, is_extended_id=False),
                                   can.Message(arbitration_id=FT_B, data=b, is_extended_id=False)]))
    return pool


def _haptic_pool(rng, n=256):
    """Good TPDO pairs answering SYNC counter (index % 240) + 1: (position, frames)."""
    pool = []
    for i in range(n):
        p = rng.uniform(-0.3, 0.3, 3)
        R = pin.exp3(rng.normal(size=3))
        pool.append((p, [can.Message(arbitration_id=H["tpdo1"], data=haptic.encode_position(p, 1, 1), is_extended_id=False),
                         can.Message(arbitration_id=H["tpdo2"], data=haptic.encode_orientation(R, i % haptic.SYNC_MAX + 1),
                                     is_extended_id=False)]))
    return pool


def _frame_path_fuzz(drv, frames, pool, expected, check, rng):
    """Random frames in bursts of 0-8, each burst followed by a good reply pair."""
    steps = true_steps = i = 0
    while i < len(frames):
        k = int(rng.integers(0, 9))
        noise, i = frames[i:i + k], i + k
        truth, good = pool[steps % len(pool)]
        ex = feed(drv, noise + good, expected, context=steps % len(pool) % haptic.SYNC_MAX + 1)
        assert ex.complete
        ok = check(ex, truth)
        drv._settle(ex, used=True)
        steps += 1
        if not any(_forged(m, expected) for m in noise):
            assert ok  # good frames after bad ones still decode
            true_steps += 1
    assert drv.frames_in == len(frames) + 2 * steps and drv.frames_used == 2 * steps and balanced(drv)
    assert drv.stats.error_frames == sum(m.is_error_frame for m in frames)
    assert true_steps > 0.9 * steps
    # A frame with a reply's ID and DLC (and, for the haptic, this cycle's echo) cannot be
    # told from the reply: the driver then reports that frame's content.


def test_ft_frame_path_fuzz(rng):
    drv = ATIFTDriver(ATIFTConfig())
    own = [ati.can_id(FT_BASE, op) for op in range(16)]
    frames = random_frames(rng, N_DIRECT, own, [FT_A, FT_B])
    expected = {FT_A: 8, FT_B: 6}
    _frame_path_fuzz(drv, frames, _ft_pool(rng), expected,
                     lambda ex, truth: ati.decode_gauges(ex.got[FT_A].data, ex.got[FT_B].data) == truth, rng)
    # An independent count of one more bucket.
    assert drv.foreign_frames == sum(1 for m in frames if not m.is_error_frame and (m.is_extended_id or m.arbitration_id >> 4 != FT_BASE))


def test_haptic_frame_path_fuzz(rng):
    drv = HapticDriver()
    own = [fc + NODE for fc in (0x080, 0x100, 0x180, 0x200, 0x280, 0x300, 0x380, 0x480, 0x580, 0x600, 0x700)]
    frames = random_frames(rng, N_DIRECT, own, [H["tpdo1"], H["tpdo2"], H["emcy"], H["heartbeat"]])
    expected = {H["tpdo1"]: 8, H["tpdo2"]: 7}

    def check(ex, p):
        pos, _, _ = haptic.decode_position(ex.got[H["tpdo1"]].data)
        return np.max(np.abs(np.array(pos) - p)) <= 0.5 * haptic.POS_SCALE + 1e-15

    _frame_path_fuzz(drv, frames, _haptic_pool(rng), expected, check, rng)
    assert drv.foreign_frames == sum(1 for m in frames if not m.is_error_frame and (m.is_extended_id or m.arbitration_id & 0x7F != NODE))


class Rogue:
    """A node that answers each cyclic request with random frames (never ones the real node
    would react to, never a valid-looking reply)."""

    def __init__(self, bus, rng, is_request, harmful, own, replies):
        self.bus, self.rng, self.is_request, self.harmful = bus, rng, is_request, harmful
        self.own, self.replies = own, replies
        self.sent = 0

    def service(self):
        while (m := self.bus.recv(0)) is not None:
            if self.is_request(m):
                for f in random_frames(self.rng, int(self.rng.integers(0, 4)), self.own, self.replies):
                    if not self.harmful(f):
                        self.bus.send(f)
                        self.sent += 1


def _bus_fuzz(tag, node_cls, driver_cls, rng, is_request, harmful, own, replies, cycle):
    """Rogue nodes send random frames before and after the real node's replies, on a
    python-can virtual bus; ``cycle(drv, node)`` runs and checks one cycle."""
    ch = f"test_fuzz_{tag}_{next(_channels)}"
    sbus = ServicedBus(can.Bus(interface="virtual", channel=ch))
    before = Rogue(can.Bus(interface="virtual", channel=ch), rng, is_request, harmful, own, replies)
    node = node_cls(can.Bus(interface="virtual", channel=ch))
    after = Rogue(can.Bus(interface="virtual", channel=ch), rng, is_request, harmful, own, replies)
    for n in (before, node, after):  # serviced in this order after every send
        sbus.register(n)
    drv = driver_cls(bus=sbus)
    try:
        drv.connect()
        base_in, base_node = drv.frames_in, node.frames_sent
        for _ in range(N_BUS_CYCLES):
            cycle(drv, node)
        drv._drain()
    finally:
        sbus.shutdown()
        node.close()
        before.bus.shutdown()
        after.bus.shutdown()
    sent = before.sent + after.sent
    from_node = node.frames_sent - base_node  # the replies, plus heartbeats on the haptic node
    assert sent > 2 * N_BUS_CYCLES and from_node >= 2 * N_BUS_CYCLES and balanced(drv)
    assert drv.frames_in - base_in == sent + from_node


def test_ft_fuzz_through_the_virtual_bus(rng):
    def harmful(f):  # requests the real node would answer, or a perfect forgery
        req = f.arbitration_id >> 4 == FT_BASE and ati.REQUEST_DLC.get(f.arbitration_id & 0xF) == f.dlc
        return not f.is_error_frame and not f.is_extended_id and (req or _forged(f, {FT_A: 8, FT_B: 6}))

    def cycle(drv, node):
        s = drv.read()
        assert not s.stale and np.array_equal(s.gauges, node.last_gauges)

    own = [ati.can_id(FT_BASE, op) for op in range(16)]
    _bus_fuzz("ft", SimFTNode, ATIFTDriver, rng, lambda m: m.arbitration_id == FT_A and m.dlc == 0,
              harmful, own, [FT_A, FT_B], cycle)


def test_haptic_fuzz_through_the_virtual_bus(rng):
    def harmful(f):
        if f.is_error_frame or f.is_extended_id:
            return False
        return f.arbitration_id in (haptic.COB_NMT, haptic.COB_SYNC, H["rpdo1"]) or _forged(f, {H["tpdo1"]: 8, H["tpdo2"]: 7})

    def cycle(drv, node):
        assert not drv.read().stale
        drv.send_force(np.zeros(6))

    own = [fc + NODE for fc in (0x100, 0x180, 0x280, 0x300, 0x380, 0x480, 0x700)]
    _bus_fuzz("haptic", SimHapticNode, HapticDriver, rng, lambda m: m.arbitration_id == haptic.COB_SYNC,
              harmful, own, [H["tpdo1"], H["tpdo2"]], cycle)


@settings(max_examples=400, deadline=None)
@given(aid=st.integers(0, (1 << 29) - 1), data=st.binary(max_size=8), dlc=st.integers(0, 15),
       ext=st.booleans(), err=st.booleans(), rtr=st.booleans(), in_exchange=st.booleans())
def test_any_single_frame_lands_in_exactly_one_bucket(aid, data, dlc, ext, err, rtr, in_exchange):
    for drv, expected in ((ATIFTDriver(), {FT_A: 8, FT_B: 6}), (HapticDriver(), {H["tpdo1"]: 8, H["tpdo2"]: 7})):
        kept = 0  # replies stored in the exchanges of earlier iterations
        for arb in (aid, aid & 0x7FF, FT_A, H["tpdo2"], H["emcy"]):
            m = can.Message(arbitration_id=arb, data=data, dlc=dlc, is_extended_id=ext and arb > 0x7FF,
                            is_error_frame=err, is_remote_frame=rtr)
            ex = Exchange(dict(expected), context=1) if in_exchange else None
            before = drv.frames_in
            drv.offer(m, ex)
            assert drv.frames_in == before + 1
            s = drv.stats
            outside = s.bad_frames + s.unknown_frames + s.error_frames + drv.foreign_frames + drv.async_frames
            stored = len(ex.got) if ex else 0
            assert drv.frames_in == outside + kept + stored + drv.frames_used
            kept += stored


def test_a_valid_reply_is_stored_once_and_counted_once():
    """The case hypothesis rarely draws: a well-formed ATI gauge reply inside an exchange."""
    drv = ATIFTDriver()
    ex = Exchange({FT_A: 8, FT_B: 6}, context=1)
    drv.offer(can.Message(arbitration_id=FT_A, data=bytes(8), dlc=8, is_extended_id=False), ex)
    s = drv.stats
    assert list(ex.got) == [FT_A] and drv.frames_in == 1
    assert s.bad_frames + s.unknown_frames + s.error_frames + drv.foreign_frames + drv.async_frames == 0
