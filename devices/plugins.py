"""forcelfd's own devices as plug-ins (entry points of ``pyproject.toml``; see
:class:`forcelfd.interfaces.DevicePlugin` and :mod:`forcelfd.registry`).

- ``ati-netcanoem``: the ATI NETCANOEM F/T sensor (:class:`.ati.ATIFTDriver`), simulated by
  :class:`.sim_nodes.SimFTNode` answering with the same frames;
- ``canopen-haptic``: the CANopen-style haptic master (:class:`.haptic.HapticDriver`),
  simulated by :class:`.sim_nodes.SimHapticNode`; its ``open`` takes ``render=`` (the
  renderer's config), so the force clamp and rate limit hold at the device's output
  (``forcelfd.app.teach.open_haptic``).
- ``ati-netft``: an ATI Net F/T box over RDT/UDP (:class:`.netft.NetFTDriver`); its "bus" is
  the box's ``HOST[:PORT]``; no simulated CAN node (:class:`.netft.SimNetFT` streams on UDP).
- ``forcedimension``: a Force Dimension device through its DHD SDK (:class:`.dhd.DHDHaptic`,
  optional extra ``forcedimension``; the SDK's libdrd is the vendor's, not on PyPI); its "bus"
  is ``usb`` or ``usb:INDEX``; no simulated node.
- ``ur-rtde``: a Universal Robots arm through ur_rtde (:class:`.ur_arm.URArm`, optional extra
  ``ur``); its "bus" is the controller's address (``--arm-bus HOST``); it ignores the
  simulated world (:class:`.rtde.SimURController` is the simulated controller on loopback).
"""

from __future__ import annotations

from forcelfd.interfaces import DevicePlugin

from .ati import ATIFTConfig, ATIFTDriver
from .haptic import HapticConfig, HapticDriver
from .sim_nodes import SimFTNode, SimHapticNode


def _open_ft(bus: str, bus_obj=None, clock_ns=None) -> ATIFTDriver:
    return ATIFTDriver(ATIFTConfig(bus=bus), bus=bus_obj, clock_ns=clock_ns)


def _describe_ft(ft: ATIFTDriver) -> dict:
    return {"bus": str(ft.config.bus), "serial": ft.serial, "firmware": list(ft.firmware)}


def _open_haptic(bus: str, bus_obj=None, clock_ns=None, render=None) -> HapticDriver:
    """``render``: the renderer's :class:`forcelfd.rendering.RenderConfig`, whose clamp and rate
    limit the driver then keeps on the bus (:meth:`.haptic.HapticConfig.for_renderer`); None:
    the defaults (the default renderer's)."""
    config = HapticConfig(bus=bus) if render is None else HapticConfig.for_renderer(render, bus=bus)
    return HapticDriver(config, bus=bus_obj, clock_ns=clock_ns)


def _describe_haptic(h: HapticDriver) -> dict:
    c = h.config
    out = {"bus": str(c.bus), "node_id": c.node_id, "force_limit_n": c.force_limit_n,
           "torque_limit_nm": c.torque_limit_nm}
    if h.device_config is not None:  # read over SDO at connect (haptic_canopen.use_sdo)
        out["device"] = h.device_config
    return out


def _open_netft(bus: str, bus_obj=None, clock_ns=None):
    from .netft import NetFTConfig, NetFTDriver

    if bus_obj is not None:
        from forcelfd.errors import ConfigError

        raise ConfigError("the Net F/T speaks UDP, not CAN: give its address (--ft-bus HOST[:PORT]), not a CAN bus")
    return NetFTDriver(NetFTConfig.parse(bus), clock_ns=clock_ns)


def _describe_netft(ft) -> dict:
    c = ft.config
    return {"bus": f"{c.host}:{c.port}", "protocol": "ATI RDT over UDP", "serial": ft.serial,
            "counts_per_force": c.counts_per_force, "counts_per_torque": c.counts_per_torque}


ATI_NETCANOEM = DevicePlugin("ati-netcanoem", "ft", open=_open_ft, simulate=SimFTNode, describe=_describe_ft)
CANOPEN_HAPTIC = DevicePlugin("canopen-haptic", "haptic", open=_open_haptic, simulate=SimHapticNode,
                              describe=_describe_haptic)
ATI_NETFT = DevicePlugin("ati-netft", "ft", open=_open_netft, simulate=None, describe=_describe_netft)


def _open_ur(world=None, bus_obj=None, clock_ns=None, bus: str | None = None):
    """``bus``: the controller's address (the simulated ``world`` is not moved by a real arm)."""
    from forcelfd.errors import ConfigError

    from .ur_arm import URArm, URArmConfig

    if not bus:
        raise ConfigError("the ur-rtde arm needs its controller's address: --arm-bus HOST")
    return URArm(URArmConfig(host=bus.removeprefix("ur:")), clock_ns=clock_ns)


def _describe_ur(arm) -> dict:
    from forcelfd.robot import ur5_urdf_path

    c = arm.config
    return {"kind": "Universal Robots arm through ur_rtde (RTDE)", "bus": c.host, "robot_model": arm.robot_model,
            "polyscope_major": arm.polyscope_major, "frequency_hz": c.frequency_hz, "servo_time_s": arm.servo_time_s,
            "velocity_limit_fraction": c.velocity_limit_fraction, "position_margin_rad": c.position_margin_rad,
            "urdf": str(ur5_urdf_path())}


UR_RTDE = DevicePlugin("ur-rtde", "arm", open=_open_ur, simulate=None, describe=_describe_ur)


def _open_dhd(bus: str, bus_obj=None, clock_ns=None, render=None):
    """``render``: the renderer's RenderConfig, whose clamps and rates the device keeps."""
    from forcelfd.errors import ConfigError

    from .dhd import DHDConfig, DHDHaptic

    if bus_obj is not None:
        raise ConfigError("a Force Dimension device is on USB, not CAN: --haptic-bus usb (or usb:INDEX)")
    base = DHDConfig.parse(bus)
    config = base if render is None else DHDConfig.for_renderer(render, device_index=base.device_index)
    return DHDHaptic(config, clock_ns=clock_ns)


def _describe_dhd(h) -> dict:
    c = h.config
    return {"bus": "usb" if c.device_index is None else f"usb:{c.device_index}", "sdk": "Force Dimension DHD",
            "system": h.system_name, "force_limit_n": c.force_limit_n, "torque_limit_nm": c.torque_limit_nm}


FORCEDIMENSION = DevicePlugin("forcedimension", "haptic", open=_open_dhd, simulate=None, describe=_describe_dhd)
