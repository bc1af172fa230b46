"""The fast path's bus pieces: Frame copies, the empty-queue check, request/collect, and the
cross-process udp_multicast link (real python-can buses throughout)."""

from __future__ import annotations

import contextlib
import copy
import time

import can
import numpy as np
import pytest

from forcelfd.devices import ATIFTDriver, HapticDriver
from forcelfd.devices.bus import (DatagramBus, Frame, datagram_link, empty_check, frame, free_udp_port, udp_bus,
                                  udp_link)
from forcelfd.devices.sim_nodes import serviced_ft, serviced_haptic

FIELDS = [a for a in can.Message.__slots__ if not a.startswith("_")]


def test_frame_is_the_message_python_can_builds_and_copies_the_same():
    m = can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False)
    f = frame(0x123, b"\x01\x02\x03")
    assert all(getattr(f, a) == getattr(m, a) for a in FIELDS) and f.equals(m)
    f.channel = "ft0"
    c = copy.deepcopy(f)
    assert type(c) is Frame and c.equals(f) and all(getattr(c, a) == getattr(f, a) for a in FIELDS)
    assert c.data is not f.data and isinstance(c.data, bytearray)  # a real copy of the payload
    c.data[0] = 0xFF
    assert f.data[0] == 0x01
    # through python-can's virtual bus (which deep-copies for each receiver)
    a, b = can.Bus(interface="virtual", channel="frame-t"), can.Bus(interface="virtual", channel="frame-t")
    try:
        a.send(f)
        got = b.recv(0)
        assert type(got) is Frame and got.arbitration_id == 0x123 and bytes(got.data) == b"\x01\x02\x03"
        assert got is not f and got.channel == "frame-t"
    finally:
        a.shutdown()
        b.shutdown()


def test_empty_check_says_empty_exactly_when_recv_finds_nothing():
    a, b = can.Bus(interface="virtual", channel="empty-t"), can.Bus(interface="virtual", channel="empty-t")
    waiting = empty_check(b)
    try:
        assert waiting() is False and b.recv(0) is None
        a.send(frame(0x10, b"\x01"))
        a.send(frame(0x11, b"\x02"))
        assert waiting() is True
        assert b.recv(0).arbitration_id == 0x10 and waiting() is True
        assert b.recv(0).arbitration_id == 0x11 and waiting() is False and b.recv(0) is None
    finally:
        a.shutdown()
        b.shutdown()
    assert waiting() is True  # a closed bus: recv must run (and raise)
    with pytest.raises(can.CanOperationError):
        b.recv(0)
    other = udp_bus("ff11::7079", free_udp_port(), "x")
    try:
        assert empty_check(other) is None  # other interfaces: unknown, always recv
    finally:
        other.shutdown()


def test_request_then_collect_is_a_read():
    """Two serviced F/T sensors fed the same gauges: request()/collect() around a haptic read
    gives the sample read() gives, and the same counters."""
    with _two_fts_and_a_haptic("rc", 5) as (a, b, hap):
        for _ in range(5):
            s1 = a.read()
            b.request()
            hap.read()
            s2 = b.collect()
            assert not s1.stale and not s2.stale
            np.testing.assert_array_equal(s1.gauges, s2.gauges)
            np.testing.assert_array_equal(s1.wrench_sensor, s2.wrench_sensor)
        assert (a.stats.requests, a.stats.good, a.frames_used) == (b.stats.requests, b.stats.good, b.frames_used)
        with pytest.raises(Exception, match="collect"):
            b.collect()


@contextlib.contextmanager
def _two_fts_and_a_haptic(tag: str, n: int):
    """Two serviced F/T sensors fed the same ``n`` gauge vectors and a serviced haptic device,
    connected; closed on exit."""
    gauges = [np.array([100, -200, 300, -400, 500, -600]) + k for k in range(n)]
    pairs = [serviced_ft(f"{tag}-ft{i}", gauge_source=iter(gauges).__next__) for i in range(2)]
    sh, _ = serviced_haptic(f"{tag}-hap")
    a, b = (ATIFTDriver(bus=bus) for bus, _ in pairs)
    hap = HapticDriver(bus=sh)
    try:
        for d in (a, b, hap):
            d.connect()
        yield a, b, hap
    finally:
        for d in (a, b, hap):
            d.disconnect()
        for bus, node in [*pairs, (sh, None)]:
            bus.shutdown()
            if node is not None:
                node.close()


def test_prefetch_takes_the_replies_and_collect_gives_the_sample_read_gives():
    """Two serviced F/T sensors fed the same gauges and a haptic device: the replies taken by
    prefetch() (the loop's slack) make the same samples and the same counters as a read(); a
    bound already passed takes nothing and leaves the replies to collect()."""
    far = time.monotonic_ns() + 10**10
    with _two_fts_and_a_haptic("pf", 7) as (a, b, hap):
        assert b.prefetch(far) == 0 and not b.replies_in  # nothing pending
        for _ in range(5):
            s1 = a.read()
            b.request()
            hap.request()
            assert (b.prefetch(far, wait=False), hap.prefetch(far, wait=False)) == (2, 2)
            assert b.replies_in and hap.replies_in
            assert b.prefetch(far) == 0  # complete: nothing more is taken
            s2, h = b.collect(), hap.collect()
            assert not s1.stale and not s2.stale and not h.stale
            np.testing.assert_array_equal(s1.gauges, s2.gauges)
            np.testing.assert_array_equal(s1.wrench_sensor, s2.wrench_sensor)
        b.request()
        a.request()
        assert b.prefetch(time.monotonic_ns() - 1) == 0 and not b.replies_in
        s1, s2 = a.collect(), b.collect()
        assert not s2.stale and np.array_equal(s1.gauges, s2.gauges)
        assert (a.stats.requests, a.stats.good, a.frames_used, a.frames_in) == \
            (b.stats.requests, b.stats.good, b.frames_used, b.frames_in)
        assert (b.prefetched_frames, hap.prefetched_frames, a.prefetched_frames) == (10, 10, 0)
        assert b.stats.bad_frames == 0 and b.stats.stale == 0


def test_prefetch_waits_for_a_reply_from_another_thread_until_its_bound():
    """A node answering from its own thread (python-can virtual bus): prefetch waits for its
    replies; when the node drops one it waits until the bound and no longer, and collect()
    then decides the sample is stale."""
    from forcelfd.devices import FaultInjector
    from forcelfd.devices.sim_nodes import SimFTNode

    faults = FaultInjector(seed=0)
    node = SimFTNode(can.Bus(interface="virtual", channel="pf-thread"), faults=faults).start()
    host = can.Bus(interface="virtual", channel="pf-thread")
    drv = ATIFTDriver(bus=host)
    try:
        drv.connect()
        for _ in range(3):
            drv.request()
            assert drv.prefetch(time.monotonic_ns() + 2 * 10**9) == 2 and drv.replies_in
            assert not drv.collect().stale
        faults.inject("drop", 1)
        drv.request()
        until = time.monotonic_ns() + 30_000_000
        assert drv.prefetch(until) == 0 and not drv.replies_in
        assert until <= time.monotonic_ns() < until + 500_000_000  # waited to the bound, then returned
        assert drv.collect().stale and drv.stats.stale == 1 and drv.stats.good == 3
    finally:
        drv.disconnect()
        host.shutdown()
        node.close()


def test_udp_link_carries_frames_between_members_but_never_back_to_the_sender():
    ports = (free_udp_port(), free_udp_port())
    host, dev = udp_link("ff11::7079", ports, "host"), udp_link("ff11::7079", ports, "device")
    try:
        host.send(frame(0x200))
        got = dev.recv(1.0)
        assert got.arbitration_id == 0x200 and got.dlc == 0
        dev.send(frame(0x200, bytes(range(8))))
        dev.send(frame(0x201, bytes(range(6))))
        replies = [host.recv(1.0), host.recv(1.0)]
        assert [(m.arbitration_id, bytes(m.data)) for m in replies] == [(0x200, bytes(range(8))), (0x201, bytes(range(6)))]
        assert host.recv(0.01) is None and dev.recv(0.01) is None  # no member hears itself
    finally:
        host.shutdown()
        dev.shutdown()
    port = free_udp_port()
    p, q = udp_bus("ff11::7079", port, "p"), udp_bus("ff11::7079", port, "q")
    try:
        p.send(frame(0x300, b"\x07"))
        assert q.recv(1.0).arbitration_id == 0x300
        assert p.recv(0.05) is None and p.own_dropped == 1  # heard its own frame and dropped it
    finally:
        p.shutdown()
        q.shutdown()


def _median_empty_poll_s(bus, n: int = 100) -> float:
    """The median wall time of ``n`` ``recv(0)`` calls on an empty bus, each of which must
    return None; a poll that waited even one period (1 ms) shows in the median whatever the load."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        assert bus.recv(0) is None
        times.append(time.perf_counter() - t0)
    return sorted(times)[n // 2]


def test_udp_link_polls_without_waiting_and_keeps_filters():
    """recv(0) (the drivers' drain and their collect past the deadline) returns a frame that is
    already queued and None at once on an empty socket; with filters set they still apply."""
    ports = (free_udp_port(), free_udp_port())
    host, dev = udp_link("ff11::7079", ports, "host"), udp_link("ff11::7079", ports, "device")
    try:
        assert _median_empty_poll_s(host) < 1e-3  # no waiting (the median: robust to a busy machine)
        dev.send(frame(0x190, bytes(range(8))))
        deadline = time.perf_counter() + 1.0
        while (m := host.recv(0)) is None and time.perf_counter() < deadline:
            time.sleep(0.001)
        assert m is not None and (m.arbitration_id, bytes(m.data)) == (0x190, bytes(range(8)))
        _check_filters(host, dev)
    finally:
        host.shutdown()
        dev.shutdown()


def _check_filters(rx, tx) -> None:
    rx.set_filters([{"can_id": 0x191, "can_mask": 0x7FF, "extended": False}])
    tx.send(frame(0x190, b"\x01"))
    tx.send(frame(0x191, b"\x02"))
    got = rx.recv(1.0)
    assert (got.arbitration_id, bytes(got.data)) == (0x191, b"\x02")  # 0x190 filtered out


def _datagram_pair():
    ports = (free_udp_port(), free_udp_port())
    return datagram_link(ports, "host"), datagram_link(ports, "device")


def test_forcelfd_udp_carries_every_kind_of_classic_frame_exactly_and_never_back_to_the_sender():
    """SocketCAN's struct can_frame through python-can's own codec: standard and extended IDs,
    0-8 data bytes, remote and error frames arrive as they were sent, in order."""
    host, dev = _datagram_pair()
    sent = [can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(range(8))),
            can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\x01\x02\x03"),
            can.Message(arbitration_id=0x080, is_extended_id=False, data=b""),
            can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=4),
            can.Message(arbitration_id=0x040, is_extended_id=False, is_error_frame=True, data=bytes(8)),
            frame(0x1B0, bytes(range(6)))]
    try:
        for m in sent:
            host.send(m)
        got = [dev.recv(1.0) for _ in sent]
        for m, g in zip(sent, got):
            assert (g.arbitration_id, g.is_extended_id, g.is_remote_frame, g.is_error_frame, g.dlc) == \
                (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.dlc)
            # a remote frame carries dlc zero bytes, as python-can's socketcan receive gives it
            assert bytes(g.data) == (bytes(m.dlc) if m.is_remote_frame else bytes(m.data)) and g.is_rx
        assert host.recv(0.01) is None and dev.recv(0) is None  # nothing came back to the sender
        dev.send(frame(0x201, b"\x09"))
        assert bytes(host.recv(1.0).data) == b"\x09"
    finally:
        host.shutdown()
        dev.shutdown()


def test_forcelfd_udp_is_a_python_can_interface_and_polls_waits_and_filters():
    a, b = free_udp_port(), free_udp_port()
    x = can.Bus(interface="forcelfd_udp", channel=f"{a}>{b}")
    y = can.Bus(interface="forcelfd_udp", channel=f"{b}>{a}")
    try:
        assert isinstance(x, DatagramBus) and "forcelfd_udp" in can.VALID_INTERFACES
        assert _median_empty_poll_s(x) < 1e-3  # no waiting (the median: robust to a busy machine)
        t0 = time.perf_counter()
        assert x.recv(0.05) is None
        assert 0.04 <= time.perf_counter() - t0 < 5.0  # a timed receive waits its timeout, then returns
        _check_filters(x, y)
    finally:
        x.shutdown()
        y.shutdown()


def test_forcelfd_udp_loses_frames_with_no_peer_and_refuses_bad_channels():
    from forcelfd.errors import ConfigError, DeviceError

    a, b = free_udp_port(), free_udp_port()
    lonely = DatagramBus(f"{a}>{b}")
    try:
        for _ in range(3):
            lonely.send(frame(0x100))  # nobody listens on b: lost, as on a bus with no other node
        assert lonely.recv(0.01) is None and 1 <= lonely.lost <= 3
    finally:
        lonely.shutdown()
    with pytest.raises(ConfigError, match="PORT>PEER_PORT"):
        DatagramBus("5000")
    taken = DatagramBus(f"{a}>{b}")
    try:
        with pytest.raises(DeviceError, match="free ports"):
            DatagramBus(f"{a}>{b}")  # the port is bound already
    finally:
        taken.shutdown()
