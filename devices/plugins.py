"""forcelfd's own devices as plug-ins (entry points of ``pyproject.toml``; see
:class:`forcelfd.interfaces.DevicePlugin` and :mod:`forcelfd.registry`).

- ``ati-netcanoem``: the ATI NETCANOEM F/T sensor (:class:`.ati.ATIFTDriver`), simulated by
  :class:`.sim_nodes.SimFTNode` answering with the same frames;
- ``canopen-haptic``: the CANopen-style haptic master (:class:`.haptic.HapticDriver`),
  simulated by :class:`.sim_nodes.SimHapticNode`; its ``open`` takes ``render=`` (the
  renderer's config), so the force clamp and rate limit hold at the device's output
  (``forcelfd.app.teach.open_haptic``).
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
    return {"bus": str(c.bus), "node_id": c.node_id, "force_limit_n": c.force_limit_n,
            "torque_limit_nm": c.torque_limit_nm}


ATI_NETCANOEM = DevicePlugin("ati-netcanoem", "ft", open=_open_ft, simulate=SimFTNode, describe=_describe_ft)
CANOPEN_HAPTIC = DevicePlugin("canopen-haptic", "haptic", open=_open_haptic, simulate=SimHapticNode,
                              describe=_describe_haptic)
