"""CAN devices: ATI NETCANOEM F/T sensor and a CANopen-style haptic master.

DBC files are the specification (``ati_ft.dbc``, ``haptic.dbc``); ``struct`` codecs carry the
1 kHz path and are tested frame for frame against cantools.  The drivers implement
:class:`forcelfd.interfaces.FTSensor` / :class:`forcelfd.interfaces.HapticDevice` over any
python-can bus; the simulated nodes answer on a python-can bus with the same frames.
See ``README.md`` in this folder.
"""

from .ati import ATIFTConfig, ATIFTDriver
from .bus import BusConfig, ServicedBus, open_bus
from .capture import Capture
from .faults import FaultInjector
from .haptic import HapticConfig, HapticDriver
from .sim_nodes import SimFTNode, SimHapticConfig, SimHapticNode, serviced_ft, serviced_haptic

__all__ = [
    "ATIFTConfig", "ATIFTDriver", "BusConfig", "ServicedBus", "open_bus", "Capture", "FaultInjector",
    "HapticConfig", "HapticDriver", "SimFTNode", "SimHapticConfig", "SimHapticNode", "serviced_ft",
    "serviced_haptic",
]
