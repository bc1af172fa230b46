"""``forcelfd identify`` with the lab's own devices: the F/T sensor and the arm by registered
name (:mod:`forcelfd.registry`), the sensor on its bus, on the wall clock.

The simulated default (no ``ft_bus``) stays :class:`forcelfd.app.teach.TeachSession`'s
identification on the simulated clock.  Here the devices are opened as ``forcelfd teleop``
opens them (:class:`forcelfd.interfaces.DevicePlugin`): the F/T sensor by
``FT_SENSORS.load(name).open(bus, None, clock_ns)`` (the driver opens its own link: a CAN bus,
a Net F/T's address), the arm by ``ARMS.load(name).open(world, None, clock_ns)`` (the
simulated arm moves the task's world, which steps in the wall clock's slack; a hardware arm
would take no world).  :func:`forcelfd.calibrate.identify_payload` then drives the arm
through the still poses and reads the sensor, as in simulation.

Build, then :meth:`DeviceIdentify.run`; in between, :attr:`DeviceIdentify.clock` takes
steppers (``add_stepper``: a test's simulated device fed by the simulated world).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from ..calibrate import IdentifiedPayload, IdentifyConfig, identify_payload
from ..clock import WallClock
from ..errors import ConfigError
from ..registry import ARMS, FT_SENSORS, get_task
from .teach import TeachConfig, make_runner, open_arm, run_closers


@dataclass(frozen=True)
class DeviceIdentifyConfig:
    """``task``: whose container (a registered task); ``ft_device`` / ``ft_bus``: the F/T
    sensor's registered name and its bus ("INTERFACE:CHANNEL" for CAN, "HOST[:PORT]" for a
    Net F/T); ``arm``: the arm's registered name, ``arm_bus`` its address when it is hardware
    (``ur-rtde``: the controller's; None for the simulated UR5); ``seed``: recorded, and seeds the task's
    world; ``identify``: the procedure; ``rt_priority`` / ``cpu``: the wall clock's
    SCHED_FIFO priority and CPU (as ``forcelfd teleop``)."""

    ft_bus: str
    task: str = "ball-in-box"
    ft_device: str = "ati-netcanoem"
    arm: str = "sim-ur5"
    arm_bus: str | None = None
    seed: int = 0
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    rt_priority: int | None = None
    cpu: int | None = None

    def __post_init__(self):
        get_task(self.task)  # an unknown task: ConfigError listing the known ones
        if not isinstance(self.ft_bus, str) or not self.ft_bus:
            raise ConfigError("identifying with a hardware F/T sensor needs its bus (--ft-bus)")
        if not isinstance(self.identify, IdentifyConfig):
            raise ConfigError(f"identify must be an IdentifyConfig, got {type(self.identify).__name__}")
        if self.rt_priority is not None and not 1 <= self.rt_priority <= 99:
            raise ConfigError(f"SCHED_FIFO priority must be 1-99, got {self.rt_priority}")


class DeviceIdentify:
    """The devices of ``config`` opened and connected, the task's container emptied, a wall
    clock stepping the task's world.  :meth:`run` identifies; :meth:`close` (or a ``with``
    block) disconnects.  ``ft``, ``arm``, ``clock``, ``world`` are public."""

    def __init__(self, config: DeviceIdentifyConfig):
        from ..robot import load_arm

        self.config = c = config
        self._closers: list[Callable[[], None]] = []
        try:
            task = get_task(c.task)
            # the task's world: what the simulated arm moves (TeachConfig only seeds the runner)
            self.runner = make_runner(TeachConfig(task=c.task, seed=c.seed), task.default_teleop())
            self.world = self.runner.world
            self.clock = WallClock(realtime=c.rt_priority is not None, priority=c.rt_priority or 80, cpu=c.cpu)
            self.clock.add_stepper(lambda t_ns: self.world.step())
            self.arm_model = load_arm()
            self.ft_plugin, self.arm_plugin = FT_SENSORS.load(c.ft_device), ARMS.load(c.arm)
            self.arm = open_arm(self.arm_plugin, self.world, self.clock.now_ns, c.arm_bus)
            self.arm.connect()
            self._closers.append(self.arm.disconnect)
            self.ft = self.ft_plugin.open(c.ft_bus, None, self.clock.now_ns)
            self.ft.connect()
            self._closers.append(self.ft.disconnect)
            self.runner.empty()  # the simulated arm's container, as the lab empties its own
        except BaseException:
            self.close()
            raise

    def run(self) -> IdentifiedPayload:
        """Identify on the wall clock; the summary also names the devices.  Raises what
        :func:`forcelfd.calibrate.identify_payload` raises (IdentificationError also for a
        sensor the arm does not move: its readings do not follow the poses)."""
        c = self.config
        self.clock.start()
        try:
            ident = identify_payload(self.ft, self.arm, self.clock, self.arm_model, c.identify, task=c.task,
                                     seed=c.seed)
        finally:
            self.clock.stop()
        ident.summary["devices"] = {
            "ft": {"name": c.ft_device, **(self.ft_plugin.describe(self.ft) if self.ft_plugin.describe else {})},
            "arm": {"name": c.arm, **(self.arm_plugin.describe(self.arm) if self.arm_plugin.describe else {})},
        }
        ident.summary["clock"] = "wall"
        ident.summary["notes"] = list(self.clock.notes)
        return ident

    def close(self) -> None:
        run_closers(self._closers)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


__all__ = ["DeviceIdentify", "DeviceIdentifyConfig"]
