"""The haptic protocol against python-canopen: its object dictionary (devices/haptic.eds) read
by canopen, the PDO mappings taken from it decode the fast codec's frames on the bus, the
heartbeat and NMT codes are CANopen's, and the configuration objects answer SDO."""

from pathlib import Path

import can
import numpy as np
import pytest

canopen = pytest.importorskip("canopen")

from forcelfd.devices import haptic as H  # noqa: E402
from forcelfd.devices.sim_nodes import SimHapticConfig, serviced_haptic  # noqa: E402

EDS = Path(H.__file__).with_name("haptic.eds")
NODE = H.DBC_NODE_ID


def _remote(node_id=NODE):
    """A python-canopen master's view of the node: PDO maps read from the EDS, fed by notify()."""
    net = canopen.Network()
    node = canopen.RemoteNode(node_id, canopen.import_od(str(EDS), node_id=node_id))
    net.add_node(node)
    node.tpdo.read(from_od=True)
    node.rpdo.read(from_od=True)
    return net, node


def test_the_object_dictionary_describes_the_protocol_and_the_simulated_device():
    _, node = _remote()
    ids = H.cob_ids(NODE)
    assert (node.tpdo[1].cob_id, node.tpdo[2].cob_id, node.rpdo[1].cob_id) == (ids["tpdo1"], ids["tpdo2"], ids["rpdo1"])
    assert node.tpdo[1].trans_type == node.tpdo[2].trans_type == 1  # every SYNC
    assert [(v.offset, v.length) for v in node.rpdo[1].map] == [(0, 11), (11, 11), (22, 11), (33, 9), (42, 9),
                                                              (51, 9), (60, 4)]
    assert sum(v.length for v in node.tpdo[1].map) == 64 and sum(v.length for v in node.tpdo[2].map) == 56
    od, sim = node.object_dictionary, SimHapticConfig()
    assert od[0x1005].default == H.COB_SYNC
    assert od[0x1017].default == round(sim.heartbeat_s * 1000)
    assert od[0x2100].default == sim.force_limit_n and od[0x2101].default == sim.torque_limit_nm
    assert od[0x2102].default == round(sim.watchdog_s * 1000)
    # CANopen's NMT command and state codes (python-canopen's tables)
    assert canopen.nmt.NMT_COMMANDS["OPERATIONAL"] == H.NMT_START
    assert canopen.nmt.NMT_COMMANDS["STOPPED"] == H.NMT_STOP
    assert canopen.nmt.NMT_COMMANDS["PRE-OPERATIONAL"] == H.NMT_PREOP
    assert canopen.nmt.NMT_COMMANDS["RESET"] == H.NMT_RESET_NODE
    assert canopen.nmt.NMT_COMMANDS["RESET COMMUNICATION"] == H.NMT_RESET_COMM
    assert {canopen.nmt.NMT_STATES[s] for s in (H.STATE_BOOT, H.STATE_STOPPED, H.STATE_OPERATIONAL,
                                                H.STATE_PREOP)} == {"INITIALISING", "STOPPED", "OPERATIONAL",
                                                                    "PRE-OPERATIONAL"}


def test_canopen_decodes_the_fast_codec_frames(rng):
    net, node = _remote()
    ids = H.cob_ids(NODE)
    for _ in range(300):
        p = rng.uniform(-0.3, 0.3, 3)
        buttons, status = int(rng.integers(0, 256)), int(rng.integers(0, 256))
        data = H.encode_position(p, buttons, status)
        net.notify(ids["tpdo1"], bytearray(data), 0.0)
        raw = [v.raw for v in node.tpdo[1].map]
        (x, y, z), b, s = H.decode_position(data)
        np.testing.assert_allclose(np.array(raw[:3]) * H.POS_SCALE, [x, y, z], rtol=0, atol=1e-15)
        assert raw[3:] == [b, s] == [buttons, status]
        # the other way: canopen's encoding of the same values is our frame
        for v, r in zip(node.tpdo[1].map, raw):
            v.raw = r
        assert bytes(node.tpdo[1].data) == data

        R = canopen_rotation(rng)
        cycle = int(rng.integers(1, H.SYNC_MAX + 1))
        data = H.encode_orientation(R, cycle)
        net.notify(ids["tpdo2"], bytearray(data), 0.0)
        raw = [v.raw for v in node.tpdo[2].map]
        q, c = H.decode_orientation(data)
        v = np.array(raw[:3]) * H.QUAT_SCALE
        np.testing.assert_allclose(v / np.linalg.norm([*v, np.sqrt(max(0, 1 - v @ v))]), q[:3], atol=1e-15)
        assert raw[3] == c == cycle

        # RPDO1: bit-mapped, 11 + 11 + 11 + 9 + 9 + 9 + 4 bits.  python-canopen 2.4 sign-extends
        # a bit-mapped field only above its most negative value (-1024, -256 read as +1024,
        # +256); the driver never sends those (its limits are within +/-1023 and +/-255 counts)
        counts = (*rng.integers(-1023, 1024, 3), *rng.integers(-255, 256, 3), int(rng.integers(0, 16)))
        net.notify(ids["rpdo1"], bytearray(H.pack_wrench_raw(*(int(c) for c in counts))), 0.0)
        assert [v.raw for v in node.rpdo[1].map] == [int(c) for c in counts]


def canopen_rotation(rng):
    import pinocchio as pin

    return pin.exp3(rng.normal(size=3))


def test_canopen_reads_the_driver_and_simulated_node_on_the_bus():
    """The real driver against the simulated node; a python-canopen master listening on the
    same virtual channel decodes every frame with the EDS's maps and follows the heartbeat."""
    channel = "canopen-check"
    host, sim = serviced_haptic(channel)
    listener = can.Bus(interface="virtual", channel=channel)
    net, node = _remote()
    drv = H.HapticDriver(H.HapticConfig(bus=f"virtual:{channel}"), bus=host, clock_ns=lambda: 0)
    try:
        drv.connect()
        sent, states = [], []
        for k in range(50):
            states.append(drv.read())
            w = np.array([3.0 * np.sin(k / 7), -2.0, 0.5 * k / 50, 0.05, -0.02 * np.cos(k), 0.01])
            sent.append(drv.send_force(w))
        seen = {"tpdo1": [], "tpdo2": [], "rpdo1": []}
        ids = H.cob_ids(NODE)
        maps = {"tpdo1": node.tpdo[1], "tpdo2": node.tpdo[2], "rpdo1": node.rpdo[1]}
        while (msg := listener.recv(0)) is not None:
            net.notify(msg.arbitration_id, bytearray(msg.data), msg.timestamp)
            for key, m in maps.items():
                if msg.arbitration_id == ids[key]:
                    seen[key].append([v.raw for v in m.map])
        assert node.nmt.state == "OPERATIONAL"  # from the node's heartbeat, as canopen reads it
        assert len(seen["tpdo1"]) == len(seen["tpdo2"]) == len(seen["rpdo1"]) == 50
        for st, t1 in zip(states, seen["tpdo1"]):
            np.testing.assert_allclose(np.array(t1[:3]) * H.POS_SCALE, st.p_device_handle, atol=1e-15)
        for w, r in zip(sent, seen["rpdo1"]):
            scale = [H.FORCE_SCALE] * 3 + [H.TORQUE_SCALE] * 3
            np.testing.assert_allclose(np.array(r[:6]) * scale, w, atol=1e-12)
    finally:
        drv.disconnect()
        listener.shutdown()
        host.shutdown()
        sim.close()


def test_the_configuration_objects_answer_sdo():
    """A python-canopen LocalNode serving the EDS and a RemoteNode reading and writing it over
    SDO (expedited transfers) on a virtual bus: what a lab's CANopen tool does with the file."""
    channel = "canopen-sdo"
    srv_net, cli_net = canopen.Network(), canopen.Network()
    srv_net.connect(interface="virtual", channel=channel)
    cli_net.connect(interface="virtual", channel=channel)
    try:
        local = canopen.LocalNode(NODE, canopen.import_od(str(EDS), node_id=NODE))
        srv_net.add_node(local)
        remote = cli_net.add_node(NODE, str(EDS))
        assert remote.sdo[0x2100].raw == pytest.approx(20.0)
        assert remote.sdo[0x1017].raw == 100
        assert remote.sdo[0x1018][1].raw == 0
        remote.sdo[0x2100].raw = 8.5
        assert local.sdo[0x2100].raw == pytest.approx(8.5)
        assert remote.sdo[0x2100].raw == pytest.approx(8.5)
    finally:
        srv_net.disconnect()
        cli_net.disconnect()


@pytest.mark.parametrize("threaded", [False, True], ids=["serviced", "threaded"])
def test_the_driver_writes_its_limits_to_the_simulated_node_over_sdo(threaded):
    """SDO on the loop's own devices: the simulated node serves the EDS (python-canopen's
    LocalNode), the driver's connect writes its limits there and reads back what the device
    enforces; the 1 kHz exchange goes on unchanged and the node applies the new limit."""
    from forcelfd.devices.haptic_canopen import serve_objects, use_sdo
    from forcelfd.devices.sim_nodes import SimHapticNode

    channel = f"canopen-sdo-{threaded}"
    if threaded:
        node = SimHapticNode(can.Bus(interface="virtual", channel=channel))
        host = can.Bus(interface="virtual", channel=channel)
    else:
        host, node = serviced_haptic(channel)
    serve_objects(node)
    if threaded:
        node.start()
    cfg = H.HapticConfig(bus=f"virtual:{channel}", force_limit_n=6.0, torque_limit_nm=0.1,
                         force_step_n=None, reply_timeout_s=0.05)
    drv = H.HapticDriver(cfg, bus=host)
    use_sdo(drv)
    try:
        drv.connect()
        assert drv.device_config["force_limit_n"] == pytest.approx(6.0)
        assert drv.device_config["torque_limit_nm"] == pytest.approx(0.1)
        assert drv.device_config["watchdog_ms"] == 10 and drv.device_config["identity"]["product_code"] == 1
        assert node.config.force_limit_n == pytest.approx(6.0)  # the node enforces the written limit
        assert drv.nmt_state == H.STATE_OPERATIONAL and drv.read().p_device_handle.shape == (3,)
        if not threaded:  # (a threaded node's 10 ms watchdog would race this check)
            # the node clamps to the limit written: a 9 N command, past the host's clamp by the
            # raw codec, as the device would see a faulty host's
            host.send(can.Message(arbitration_id=drv.ids["rpdo1"], data=H.encode_wrench([9.0, 0, 0, 0, 0, 0], 1),
                                  is_extended_id=False))
            assert node.applied[0] == pytest.approx(6.0)
    finally:
        drv.disconnect()
        if not threaded:
            host.shutdown()
        node.close()
        if threaded:
            host.shutdown()


def test_sdo_refuses_a_limit_beyond_the_wire_range_in_one_line():
    from forcelfd.devices.haptic_canopen import configure, serve_objects
    from forcelfd.errors import DeviceError

    host, node = serviced_haptic("canopen-sdo-range")
    serve_objects(node)
    drv = H.HapticDriver(H.HapticConfig(bus="virtual:canopen-sdo-range"), bus=host)
    try:
        drv.connect()
        with pytest.raises(DeviceError, match="refused an SDO transfer") as err:
            configure(drv, force_limit_n=50.0)
        assert "\n" not in str(err.value) and node.config.force_limit_n == SimHapticConfig().force_limit_n
    finally:
        drv.disconnect()
        host.shutdown()
        node.close()


def test_a_device_without_sdo_is_a_one_line_timeout():
    from forcelfd.devices.haptic_canopen import configure
    from forcelfd.errors import DeviceError

    host, node = serviced_haptic("canopen-no-sdo")  # the plain simulated node: no object dictionary served
    drv = H.HapticDriver(H.HapticConfig(bus="virtual:canopen-no-sdo"), bus=host)
    try:
        drv.connect()
        with pytest.raises(DeviceError, match="did not answer SDO"):
            configure(drv, timeout_s=0.02)
        assert drv.read().p_device_handle.shape == (3,)  # the driver still works
    finally:
        drv.disconnect()
        host.shutdown()
        node.close()
