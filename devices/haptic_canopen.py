"""The haptic device's slow parts on python-canopen: SDO over its object dictionary
(``haptic.eds``) for the limits and the configuration (docs/hardware.md).

- device side, :func:`serve_objects`: a :class:`.sim_nodes.SimHapticNode` answers SDO from
  the EDS through python-canopen's ``LocalNode`` (expedited and segmented transfers, aborts for
  unknown objects and read-only writes); its force and torque limits and its command watchdog
  are objects 0x2100-0x2102, read from and written to the node's configuration;
- host side, :func:`sdo_client`: python-canopen's ``SdoClient`` over a driver's own bus, no
  notifier thread (the 1 kHz driver reads that bus): each request is sent and the bus read until
  the node's response, every other frame handed to the driver (``offer``, heartbeats and EMCY)
  so nothing is lost; :func:`configure` writes the host's limits to the device and reads back
  what it enforces, with the device's identity; :func:`use_sdo` does it at each connect.

The 1 kHz exchange (SYNC, TPDO1, TPDO2, RPDO1) stays on the fast ``struct`` codecs of
:mod:`.haptic`: python-canopen is no real-time master (its SYNC jitter was about 1.2 ms,
canopen #285).  ``pip install "forcelfd[canopen]"``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from forcelfd.errors import ConfigError, DeviceError

from . import haptic
from .bus import frame

EDS = Path(__file__).with_name("haptic.eds")
SDO_RESPONSE, SDO_REQUEST = 0x580, 0x600  # + node ID: device to host, host to device
OBJ_FORCE_LIMIT, OBJ_TORQUE_LIMIT, OBJ_WATCHDOG_MS, OBJ_IDENTITY = 0x2100, 0x2101, 0x2102, 0x1018


def _canopen():
    try:
        import canopen
    except ImportError as err:
        raise ConfigError('SDO to the haptic device needs python-canopen: pip install "forcelfd[canopen]"') from err
    return canopen


def object_dictionary(node_id: int = haptic.DBC_NODE_ID):
    """The haptic device's object dictionary (python-canopen's) for ``node_id``."""
    return _canopen().import_od(str(EDS), node_id=node_id)


# --------------------------------------------------------------------------- device side


def serve_objects(node) -> object:
    """Make the simulated haptic ``node`` answer SDO from the EDS (in the pre-operational and
    operational states, as CANopen has it); returns the ``canopen.LocalNode``.  Reads of the
    limits and the watchdog give the node's configuration; writes change it (a force limit of
    at most the wire range, positive)."""
    canopen = _canopen()
    node_id = node.config.node_id
    out: list = []

    class _Replies(canopen.Network):
        """The LocalNode's replies, collected for the node to send (its own frames)."""

        def send_message(self, can_id, data, remote=False):
            out.append(frame(can_id, bytes(data)))

    net = _Replies()
    local = canopen.LocalNode(node_id, object_dictionary(node_id))
    net.add_node(local)
    fields = {OBJ_FORCE_LIMIT: "force_limit_n", OBJ_TORQUE_LIMIT: "torque_limit_nm"}

    def read(index, subindex, od):
        if index in fields:
            return float(getattr(node.config, fields[index]))
        if index == OBJ_WATCHDOG_MS:
            return round(node.config.watchdog_s * 1000)
        return None

    def write(index, subindex, od, data):
        if index not in fields and index != OBJ_WATCHDOG_MS:
            return
        value = od.decode_raw(data)
        if not value > 0 or (index == OBJ_FORCE_LIMIT and value > haptic.WIRE_FORCE_MAX_N) \
                or (index == OBJ_TORQUE_LIMIT and value > haptic.WIRE_TORQUE_MAX_NM):
            raise canopen.sdo.SdoAbortedError(0x06090030)  # value range of parameter exceeded
        change = {fields[index]: float(value)} if index in fields else {"watchdog_s": value / 1000}
        node.config = dataclasses.replace(node.config, **change)

    local.add_read_callback(read)
    local.add_write_callback(write)
    request = SDO_REQUEST + node_id

    def handle(aid: int, data: bytes):
        if aid != request or node.nmt_state not in (haptic.STATE_PREOP, haptic.STATE_OPERATIONAL):
            return None
        out.clear()
        net.notify(aid, bytearray(data), 0.0)
        return list(out)

    node.add_frame_handler(handle)
    return local


# --------------------------------------------------------------------------- host side


def sdo_client(driver, timeout_s: float = 0.1):
    """A ``canopen.RemoteNode`` (its ``sdo``) of the device behind ``driver`` (a connected
    :class:`.haptic.HapticDriver`), on the driver's bus with no notifier thread: each request
    reads the bus until the response (or ``timeout_s``), other frames go to ``driver.offer``."""
    canopen = _canopen()
    bus = driver.link()
    node_id = driver.config.node_id
    response = SDO_RESPONSE + node_id

    class _Pumped(canopen.Network):
        def send_message(self, can_id, data, remote=False):
            bus.send(frame(can_id, bytes(data)))
            deadline = time.monotonic() + timeout_s
            while (left := deadline - time.monotonic()) > 0:
                msg = bus.recv(left)
                if msg is None:
                    return
                if msg.arbitration_id == response:
                    self.notify(msg.arbitration_id, bytearray(msg.data), msg.timestamp)
                    return
                driver.offer(msg)

    net = _Pumped()
    remote = canopen.RemoteNode(node_id, object_dictionary(node_id))
    remote.sdo.RESPONSE_TIMEOUT = timeout_s
    net.add_node(remote)
    return remote


def configure(driver, force_limit_n: float | None = None, torque_limit_nm: float | None = None,
              timeout_s: float = 0.1) -> dict:
    """Write the given limits to the device (SDO 0x2100, 0x2101) and read back what it
    enforces, its command watchdog and its identity.  DeviceError (one line) when the device
    does not answer or refuses a value."""
    canopen = _canopen()
    node = sdo_client(driver, timeout_s)
    try:
        if force_limit_n is not None:
            node.sdo[OBJ_FORCE_LIMIT].raw = float(force_limit_n)
        if torque_limit_nm is not None:
            node.sdo[OBJ_TORQUE_LIMIT].raw = float(torque_limit_nm)
        ident = node.sdo[OBJ_IDENTITY]
        return {"force_limit_n": node.sdo[OBJ_FORCE_LIMIT].raw, "torque_limit_nm": node.sdo[OBJ_TORQUE_LIMIT].raw,
                "watchdog_ms": node.sdo[OBJ_WATCHDOG_MS].raw,
                "identity": {"vendor_id": ident[1].raw, "product_code": ident[2].raw,
                             "revision": ident[3].raw, "serial": ident[4].raw}}
    except canopen.SdoAbortedError as err:
        raise DeviceError(f"{driver.name} refused an SDO transfer: {err}") from err
    except canopen.SdoCommunicationError as err:
        raise DeviceError(f"{driver.name} did not answer SDO within {timeout_s:g} s ({err}); does the device "
                          "implement its object dictionary (devices/haptic.eds)?") from err


def use_sdo(driver, force_limit_n: float | None = None, torque_limit_nm: float | None = None,
            timeout_s: float = 0.1) -> None:
    """At each connect of ``driver`` (a hook: :meth:`.haptic.HapticDriver.add_connect_hook`),
    write its limits (default: the driver's own, ``HapticConfig.force_limit_n`` and
    ``torque_limit_nm``) to the device and keep what the device reports as
    ``driver.device_config`` (recorded in the session's ``devices`` block)."""
    _canopen()  # the one-line error now, not at connect

    def hook(d) -> None:
        d.device_config = configure(d, d.config.force_limit_n if force_limit_n is None else force_limit_n,
                                    d.config.torque_limit_nm if torque_limit_nm is None else torque_limit_nm,
                                    timeout_s)

    driver.add_connect_hook(hook)


__all__ = ["EDS", "configure", "object_dictionary", "sdo_client", "serve_objects", "use_sdo"]
