"""The simulated default, wired: MuJoCo world, sensor model, simulated CAN nodes, scripted
teacher, SimArm, the loop and the session writer.

``devices/`` and ``tasks/`` never import each other; this module connects them through
callables (the sensor model feeds the F/T node's ``gauge_source``, the teacher feeds the
haptic node's ``pose_source``).  What runs where:

- under the **simulated clock** (default) the nodes are *serviced*: each driver request is
  answered in the loop's thread right after it is sent (``ServicedBus``), and the clock
  steps the world, the sensor model and the teacher once per cycle, so the same seed gives
  the same session;
- under the **wall clock** (``realtime``) the nodes answer from their own threads on a
  python-can virtual bus, as hardware would, and the world steps in each cycle's slack;
- with **hardware** buses (``ft_bus`` / ``haptic_bus``, e.g. ``socketcan:can0``) the drivers
  open those buses instead and no simulated node is made for them: the code path of the loop
  is the same.  ``arm_bus`` opens the arm plug-in on a hardware arm (``ur-rtde``: a UR
  controller), which the loop then reads and commands in the simulated UR5's place; a
  hardware haptic device replaces the scripted teacher.

One session file per invocation (per bottle for pouring is not needed: the file marks each
demonstration with its bottle and fill level).  Demonstrations are separated by a task reset
(the arm back home, the ball at its next start) between two cycles; the loop clock runs on.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..clock import SimClock, WallClock, wall_reference
from ..errors import ConfigError
from ..filters import FilterConfig
from ..loop import Loop, Pipeline
from ..payload import AccelerationEstimator, Compensator, PayloadParams
from ..registry import ARMS, FT_SENSORS, HAPTIC_DEVICES, get_task
from ..rendering import ForceRenderer, RenderConfig
from ..robot import load_arm
from ..safety import SafetyConfig, Supervisor
from ..session import CYCLE_FIELDS, NullRecorder, SessionWriter, cycle_fields
from ..task import jsonable
from ..teleop import TeleopConfig, TeleopMapping, compiled_available

IK_CHOICES = ("auto", "python", "compiled")  # TeachConfig.ik
SERVICED_LINKS = ("direct", "linked", "virtual")  # TeachConfig.serviced_link


def names_hardware(c) -> bool:
    """Whether ``c`` (a TeachConfig, an InteractiveConfig or the command's parsed arguments)
    names any hardware bus (``ft_bus``, ``haptic_bus``, ``arm_bus``)."""
    return bool(c.ft_bus or c.haptic_bus or c.arm_bus)


MAX_DEMO_S = 600.0  # the longest demonstration (or trial) a session records, s


def check_wall_clock_settings(realtime: bool, rt_priority, cpu) -> None:
    """ConfigError when a real-time priority or a CPU is asked for on the simulated clock (they
    would be ignored): TeachConfig and InteractiveConfig."""
    if not realtime and (rt_priority is not None or cpu is not None):
        raise ConfigError("rt_priority and cpu are for the wall clock: add --realtime")


@dataclass(frozen=True)
class TeachConfig:
    """One teaching session.

    ``task``: a registered task's name (:data:`forcelfd.registry.TASKS`).  ``realtime``: wall clock (else simulated clock).
    ``ft_bus`` / ``haptic_bus``: "INTERFACE:CHANNEL" of hardware, None = simulated node.
    ``seed``: everything random (world resets, sensor noise, teacher, faults).
    ``max_demo_s``: a demonstration that has not succeeded by then ends unsuccessful;
    ``tail_s``: how long a demonstration goes on after success.
    ``teleop``: the mapping (None: the task's recommended one, ball-in-box damps the IK more).
    ``ft_fault_rates``: random fault rates of the simulated F/T node (FaultInjector kinds).
    ``rt_priority`` / ``cpu``: with the wall clock, SCHED_FIFO priority and CPU to pin to.
    ``threaded_nodes``: simulated nodes answer from their own threads (as hardware does);
    None = only under the wall clock.  Serviced nodes under the wall clock put the device
    side's work into the loop thread (no GIL hand-offs; ``forcelfd bench loop`` runs both).
    ``payload``: an identified payload (a file from ``forcelfd identify`` or a
    ``forcelfd.calibrate.IdentifiedPayload``); None = identify it first in the simulated
    world through the F/T node and driver (``identify`` says how; docs/payload.md).
    ``pipelined``: the loop sends each cycle's bus requests at the end of the cycle before
    and collects the replies at its start (``forcelfd.loop``; one period more sensor latency,
    no round trip inside the cycle); None = only under the wall clock (the simulated clock's
    serviced nodes answer at once, and its sessions stay as they were).  ``prefetch``: with
    ``pipelined`` on the wall clock, the loop takes the replies in its slack as they arrive
    (``forcelfd.loop``); False: the read stage receives them.
    ``ik``: the teleop step's implementation (``forcelfd.teleop``): "python", "compiled"
    (``forcelfd._ikstep``; ConfigError when it is not built) or "auto" (the default: compiled
    on the wall clock when built, Python on the simulated clock, whose sessions stay as
    recorded: the two agree to rounding, not bit for bit).
    ``ft_device`` / ``haptic_device`` / ``arm``: the devices by registered name
    (:mod:`forcelfd.registry`; ``forcelfd teleop --ft-device`` ...): a driver on the bus given,
    or its simulated node without one.
    ``capture``: a folder for ``ft.blf`` and ``haptic.blf``, every frame the drivers send and
    receive while the loop runs, stamped with the session's clock (``forcelfd teleop --capture``).
    ``live``: a port for a Foxglove WebSocket live view of the loop at ``live_rate_hz``
    (``forcelfd teleop --live``; docs/live.md).
    ``serviced_link``: what carries the frames between a serviced node and its driver:
    "direct" (default: the linked pair, and while nothing can observe the frames, no capture
    and no fault that could be drawn, the driver hands each frame to its node and takes the
    node's frames straight back: ``forcelfd.devices.bus.ServicedBus.direct_peer``), "linked"
    (``forcelfd.devices.bus.linked_pair``, two deques in one thread, every frame across it) or
    "virtual" (python-can's virtual bus, the reference); the same frames in the same order, so
    the same session (``tests/test_replay_speed.py``, ``tests/test_direct_exchange.py``).
    """

    task: str = "ball-in-box"
    realtime: bool = False
    ft_bus: str | None = None
    haptic_bus: str | None = None
    # a hardware arm's address (its plug-in's open gets bus=; ur-rtde: the UR controller's); None: simulated
    arm_bus: str | None = None
    seed: int = 0
    max_demo_s: float = 20.0
    tail_s: float = 0.2
    filter: FilterConfig = field(default_factory=FilterConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    teleop: TeleopConfig | None = None  # None: the task's recommended mapping
    ft_fault_rates: dict = field(default_factory=dict)
    rt_priority: int | None = None
    cpu: int | None = None
    threaded_nodes: bool | None = None
    payload: object = None  # str | Path | IdentifiedPayload | None
    identify: object = None  # forcelfd.calibrate.IdentifyConfig | None (its defaults)
    random_demos: int = 0  # ball-in-box: the last N demonstrations start at random positions
    # ball-in-box: the last len(starts) demonstrations start at these (x, y) m in the box frame
    # (after the random ones): demonstrations where a policy failed, say
    starts: tuple = ()
    pipelined: bool | None = None
    prefetch: bool = True
    ik: str = "auto"
    ft_device: str = "ati-netcanoem"
    haptic_device: str = "canopen-haptic"
    arm: str = "sim-ur5"
    # a folder: every frame on each device's bus as NAME.blf, on the session's clock
    # (forcelfd.devices.capture.SessionCapture); capture_overwrite: replace files there
    capture: object = None
    capture_overwrite: bool = False
    # a port: the Foxglove live view (forcelfd.live.LiveView) at live_rate_hz; None: none
    live: int | None = None
    live_rate_hz: float = 50.0
    serviced_link: str = "direct"
    # per-cycle fields of the caller's, appended to the cycle record ((name, type, count,
    # meaning) each, forcelfd.session.cycle_fields): written by a Loop.add_record_filler
    # (a teaching session's who-is-in-control, forcelfd.arbitration.record_fields)
    record_fields: tuple = ()

    @property
    def pipelined_io(self) -> bool:
        """Whether the loop pipelines its bus I/O (``pipelined``, None: with the wall clock)."""
        return self.realtime if self.pipelined is None else bool(self.pipelined)

    @property
    def ik_compiled(self) -> bool:
        """Whether the teleop step runs compiled (``ik``; "auto": on the wall clock when built)."""
        return self.ik == "compiled" or (self.ik == "auto" and self.realtime and compiled_available())

    @property
    def ik_step(self) -> str:
        """The teleop step that runs, as sessions and reports name it: "compiled" or "python"."""
        return "compiled" if self.ik_compiled else "python"

    def __post_init__(self):
        task = get_task(self.task)
        if self.ik not in IK_CHOICES:
            raise ConfigError(f"unknown teleop step {self.ik!r}; choose one of {', '.join(IK_CHOICES)}")
        if self.serviced_link not in SERVICED_LINKS:
            raise ConfigError(f"serviced_link must be one of {', '.join(SERVICED_LINKS)}, got {self.serviced_link!r}")
        if names_hardware(self) and not self.realtime:
            raise ConfigError("hardware buses need the wall clock: add --realtime")
        if self.threaded_nodes and not self.realtime:
            raise ConfigError("threaded simulated nodes need the wall clock (the simulated clock services them)")
        check_wall_clock_settings(self.realtime, self.rt_priority, self.cpu)
        if self.rt_priority is not None and not 1 <= self.rt_priority <= 99:
            raise ConfigError(f"SCHED_FIFO priority must be 1-99, got {self.rt_priority}")
        if not 0 < self.max_demo_s <= MAX_DEMO_S:
            raise ConfigError(f"max_demo_s must be in (0, {MAX_DEMO_S:g}] s, got {self.max_demo_s}")
        if not 0 <= self.tail_s <= 10:
            raise ConfigError(f"tail_s must be in [0, 10] s, got {self.tail_s}")
        if not (isinstance(self.random_demos, int) and self.random_demos >= 0):
            raise ConfigError(f"random_demos must be an integer >= 0, got {self.random_demos!r}")
        if self.random_demos and not task.positional_starts:
            raise ConfigError(f"random starts are an option of tasks with positional starts, not {self.task}")
        if self.starts:
            object.__setattr__(self, "starts", _check_starts(self.starts))  # frozen: normalised once
            if not task.positional_starts:
                raise ConfigError(f"given starts are an option of tasks with positional starts, not {self.task}")
        _check_payload_config(self)
        object.__setattr__(self, "record_fields", cycle_fields(self.record_fields)[len(CYCLE_FIELDS):])
        if self.live is not None and not (isinstance(self.live, int) and 0 <= self.live <= 65535):
            raise ConfigError(f"the live view's port must be 0-65535 (0: any free one), got {self.live!r}")


class _Latest:
    """A value handed from the stepper to a node (one reference swap: safe across threads)."""

    def __init__(self, value):
        self.value = value

    def get(self):
        return self.value


def _check_starts(starts) -> tuple:
    """``starts`` as a tuple of (x, y) float pairs; ConfigError when they are not."""
    try:
        out = tuple((float(x), float(y)) for x, y in starts)
    except (TypeError, ValueError):
        raise ConfigError(f"starts must be (x, y) pairs in m, got {starts!r}") from None
    if not all(math.isfinite(v) for xy in out for v in xy):
        raise ConfigError(f"starts must be finite (x, y) pairs in m, got {starts!r}")
    return out


def _check_payload_config(c: TeachConfig) -> None:
    from ..calibrate import IdentifiedPayload, IdentifyConfig

    if c.payload is not None and not isinstance(c.payload, (str, Path, IdentifiedPayload)):
        raise ConfigError(f"payload must be a payload file path or an IdentifiedPayload, "
                          f"got {type(c.payload).__name__}")
    if c.identify is not None and not isinstance(c.identify, IdentifyConfig):
        raise ConfigError(f"identify must be an IdentifyConfig, got {type(c.identify).__name__}")


def teleop_metadata(teleop: TeleopConfig, c: TeachConfig) -> dict:
    """The session's ``teleop`` metadata: the mapping's config and the step that runs (``ik``)."""
    return jsonable({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in asdict(teleop).items()}) \
        | {"ik": c.ik_step}


def attach_live(session) -> None:
    """``session.live``: the Foxglove live view of ``config.live`` (None without), a listener of
    the session's loop; it publishes in the wall clock's slack, or from its own thread on the
    simulated clock; closed with the session."""
    session.live = None
    c = session.config
    if c.live is None:
        return
    from ..live import LiveView

    ref = session.wall_reference
    offset = ref["epoch_ns"] - ref["monotonic_ns"] if ref else time.time_ns()  # simulated time from now
    live = session.live = LiveView(port=c.live, rate_hz=c.live_rate_hz, period_ns=session.clock.period_ns,
                                   arm=session.arm_model, epoch_offset_ns=offset,
                                   R_world_device=session.teleop_config.R_world_device)
    session._closers.append(live.close)
    session.loop.add_cycle_listener(live)
    if isinstance(session.clock, WallClock):
        session.clock.add_slack_task(live.slack_task)
    else:
        live.start_thread()


def tap_buses(session, buses: dict) -> list:
    """``session.capture`` (a :class:`forcelfd.devices.capture.SessionCapture` into
    ``config.capture``, on ``session.clock``) and each of ``buses`` (``name -> (bus,
    bus_obj)``) tapped by it, in order: ``bus_obj``, or the bus opened here when None (the
    driver would have opened it).  The taps close after the capture, the capture after the
    drivers (closers run in reverse)."""
    from ..devices import BusConfig, open_bus
    from ..devices.capture import SessionCapture

    c = session.config
    ref = session.wall_reference
    cap = session.capture = SessionCapture(c.capture, session.clock.now_ns, threaded=c.realtime,
                                           overwrite=c.capture_overwrite,
                                           offset_ns=ref["epoch_ns"] - ref["monotonic_ns"] if ref else 0)
    out = []
    try:
        for name, (bus, obj) in buses.items():
            own = obj is None
            if own:
                try:
                    config = BusConfig.parse(bus)
                except ConfigError:  # not a CAN bus (a Net F/T's address): its driver's own link, not captured
                    out.append(None)
                    continue
            tap = cap.tap(name, open_bus(config) if own else obj, own_bus=own)
            session._closers.append(tap.shutdown)
            out.append(tap)
    finally:
        session._closers.append(cap.stop)
    return out


def run_closers(closers: list) -> None:
    """Call each of ``closers`` in reverse order (the last opened closes first), each also
    when one before it raised, and empty the list."""
    for close in reversed(closers):
        try:
            close()
        except Exception:  # noqa: BLE001 - close the rest
            pass
    closers.clear()


def device_metadata(session) -> dict:
    """The session's ``devices`` block: each device as its plug-in describes it, and whether
    it is simulated."""
    c = session.config

    def described(plugin, device, simulated: bool) -> dict:
        d = plugin.describe(device)
        if simulated:  # the private channel's tag is a memory address: the same seed, the same file
            d["bus"] = d["bus"].replace(f"-{session._tag}", "")
        return d | {"simulated": simulated}

    return {
        "ft": described(session.ft_plugin, session.ft, c.ft_bus is None),
        "haptic": described(session.haptic_plugin, session.haptic, c.haptic_bus is None),
        "arm": session.arm_plugin.describe(session.arm),
    }


def given_payload(payload):
    """(IdentifiedPayload, source) of ``TeachConfig.payload`` (a payload file path or an
    IdentifiedPayload); raises ConfigError for a bad file."""
    from ..calibrate import IdentifiedPayload

    given = payload if isinstance(payload, IdentifiedPayload) else IdentifiedPayload.load(payload)
    return given, given.source or "the given payload"


def make_runner(c: "TeachConfig", teleop):
    """The task runner of ``c.task`` for ``teleop`` (a TeleopConfig), seeded with ``c.seed``, with
    ``c.random_demos`` random starts at the end of its schedule."""
    task = get_task(c.task)
    runner = task.runner(teleop, c.seed)
    if task.positional_starts:
        runner.random_demos = c.random_demos
    if c.starts:
        for xy in c.starts:  # off the floor: refused now, before any demonstration
            task.check_start(runner, xy)
        runner.starts = c.starts
    return runner


def _takes(fn, keyword: str) -> bool:
    """Whether ``fn`` has a parameter ``keyword`` (a plug-in's optional ``open`` keyword)."""
    import inspect

    try:
        return keyword in inspect.signature(fn).parameters
    except (TypeError, ValueError):  # a builtin or a callable without a signature
        return False


def open_haptic(plugin, bus: str, bus_obj, clock_ns, render: RenderConfig):
    """``plugin``'s haptic device on ``bus`` (or ``bus_obj``) with the renderer's limits: its
    ``open`` is given ``render=`` so the device's own clamp and rate limit are the renderer's and
    hold at its output (the frames on the bus), not only before quantisation.  A plug-in whose
    ``open`` takes no ``render`` keeps its own limits (the renderer's still apply before it)."""
    if _takes(plugin.open, "render"):
        return plugin.open(bus, bus_obj, clock_ns, render=render)
    return plugin.open(bus, bus_obj, clock_ns)


def open_arm(plugin, world, clock_ns, bus: str | None = None):
    """``plugin``'s arm: the simulated one on ``world``, or with ``bus`` (``--arm-bus``) the
    hardware one at that address (its ``open`` takes ``bus=``); ConfigError for a bus given to an
    arm that takes none."""
    if bus is None:
        return plugin.open(world, None, clock_ns)
    if not _takes(plugin.open, "bus"):
        raise ConfigError(f"the arm {plugin.name!r} takes no --arm-bus (it is not a hardware arm); drop it, or "
                          "choose a hardware arm with --arm")
    return plugin.open(world, None, clock_ns, bus=bus)


def build_loop(session) -> tuple[Pipeline, Loop]:
    """The processing chain and the 1 kHz loop of a session (:class:`TeachSession` and the
    device-process session): ``session`` has ``config`` (a :class:`TeachConfig`),
    ``arm_model``, ``teleop_config``, ``payload``, ``recorder``, ``clock``, ``ft``, ``haptic``,
    ``arm`` and ``_on_cycle``."""
    c, model = session.config, session.arm_model
    pipeline = Pipeline(
        arm_model=model,
        teleop=TeleopMapping(model, session.teleop_config, compiled=c.ik_compiled),
        compensator=Compensator(model, session.payload, "dynamic"),
        accel=AccelerationEstimator(model.model.nv),
        fir=c.filter.streaming(12),
        renderer=ForceRenderer(c.render),
        supervisor=Supervisor(model.q_lower, model.q_upper, model.dq_max, c.safety, on_event=session.recorder.event),
    )
    loop = Loop(session.clock, session.ft, session.haptic, session.arm, pipeline, session.recorder,
                on_cycle=session._on_cycle, pipelined=c.pipelined_io, prefetch=c.prefetch,
                fields=cycle_fields(c.record_fields))
    return pipeline, loop


class TeachSession:
    """Build everything for one session; :meth:`record` runs the demonstrations.

    ``out``: the session file, a path or a :class:`forcelfd.session.OutputFile` reserved
    before (``forcelfd teleop`` reserves the name first, so a second recording of it fails at
    once); None: record nothing, for benchmarks.
    Use as a context manager, or call :meth:`close` (disconnects, closes the file).
    """

    def __init__(self, config: TeachConfig, out: Path | None = None):
        self.config = c = config
        self.teleop_config = c.teleop or get_task(c.task).default_teleop()
        self.runner = make_runner(c, self.teleop_config)
        self.world = self.runner.world
        self.clock = (WallClock(realtime=c.rt_priority is not None, priority=c.rt_priority or 80, cpu=c.cpu)
                      if c.realtime else SimClock())
        self._closers: list[Callable[[], None]] = []
        self.recorder = NullRecorder()
        # the wall clock's dates: recorded in the session's metadata, used by its capture
        self.wall_reference = wall_reference() if c.realtime else {}
        try:
            self._build(out)
        except BaseException:
            self.close()  # no connected device or node thread left behind
            raise
        self.results: list[dict] = []

    # -- construction ---------------------------------------------------------------
    def _build(self, out: Path | None) -> None:
        c = self.config
        self._build_sensing()
        self._build_devices()
        self.arm_model = load_arm()
        self.payload = self._payload()
        if out is not None:
            self.recorder = SessionWriter(out, self.metadata(), block=not c.realtime,
                                          fields=cycle_fields(c.record_fields))
        self.pipeline, self.loop = build_loop(self)
        attach_live(self)
        self.clock.add_stepper(self._advance)

    def _build_sensing(self) -> None:
        from ..tasks.sensor_model import SensorModel, SensorModelConfig

        c = self.config
        self.arm_plugin = ARMS.load(c.arm)
        self.sensor = SensorModel(config=SensorModelConfig(seed=c.seed))
        self.arm = open_arm(self.arm_plugin, self.world, self.clock.now_ns, c.arm_bus)
        self.arm.connect()
        self._closers.append(self.arm.disconnect)
        self._t_session_ns = 0
        self._gauges = _Latest(self.sensor.gauges(self.world.sample.wrench_sensor, 0))
        self._handle = _Latest((np.zeros(3), np.eye(3), 0))
        self._force_applied = _Latest(np.zeros(6))

    def _build_devices(self) -> None:
        """The F/T sensor and the haptic device by name (``ft_device``, ``haptic_device``):
        their drivers on the hardware buses given, else on private virtual buses with the
        devices' simulated nodes answering there."""
        from ..devices import FaultInjector

        c = self.config
        clock_ns = self.clock.now_ns
        tag = self._tag = f"{id(self):x}"  # private virtual channels: sessions in one process do not mix
        self.ft_plugin, self.haptic_plugin = FT_SENSORS.load(c.ft_device), HAPTIC_DEVICES.load(c.haptic_device)
        self.ft_faults = FaultInjector(seed=c.seed, rates=c.ft_fault_rates)
        self.haptic_faults = FaultInjector(seed=c.seed + 1)
        ft_bus, hap_bus = c.ft_bus or f"virtual:ft-{tag}", c.haptic_bus or f"virtual:haptic-{tag}"
        self.ft_node = self.haptic_node = None
        ft_obj = hap_obj = None
        if c.ft_bus is None:
            self.ft_node, ft_obj = self._node(self.ft_plugin, ft_bus, gauge_source=self._gauges.get,
                                              faults=self.ft_faults)
        if c.haptic_bus is None:
            self.haptic_node, hap_obj = self._node(self.haptic_plugin, hap_bus, pose_source=self._handle.get,
                                                   force_sink=self._set_force, faults=self.haptic_faults)
        self.capture = None
        if c.capture is not None:
            ft_obj, hap_obj = tap_buses(self, {"ft": (ft_bus, ft_obj), "haptic": (hap_bus, hap_obj)})
        self.ft = self.ft_plugin.open(ft_bus, ft_obj, clock_ns)
        self.haptic = open_haptic(self.haptic_plugin, hap_bus, hap_obj, clock_ns, c.render)
        self.ft.connect()
        self._closers.append(self.ft.disconnect)
        self.haptic.connect()
        self._closers.append(self.haptic.disconnect)

    def _node(self, plugin, bus: str, **kw):
        """``plugin``'s simulated node on the virtual channel of ``bus``: serviced (in the
        caller's thread) or threaded."""
        import can

        from ..devices import BusConfig, ServicedBus
        from ..devices.bus import linked_pair

        cls = plugin.simulator()
        channel = BusConfig.parse(bus).channel
        threaded = self.config.realtime if self.config.threaded_nodes is None else self.config.threaded_nodes
        if threaded:
            node = cls(can.Bus(interface="virtual", channel=channel), clock_ns=self.clock.now_ns, **kw).start()
            self._closers.append(node.close)
            return node, None
        if self.config.serviced_link in ("direct", "linked"):
            host_bus, node_bus = linked_pair(channel)
        else:
            host_bus, node_bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual",
                                                                                        channel=channel)
        host = ServicedBus(host_bus, direct=self.config.serviced_link == "direct")
        self._closers.append(host.shutdown)  # the driver does not close a bus it was given
        node = cls(node_bus, clock_ns=self.clock.now_ns, **kw)
        node.attach(host)
        self._closers.append(node.close)
        return node, host

    def _set_force(self, wrench) -> None:
        self._force_applied.value = wrench

    def _payload(self) -> PayloadParams:
        """The payload the sensor carries rigidly (the empty container) and the sensor's
        offset, as the driver is tared now: from ``config.payload``, else identified first
        in the simulated world through the F/T node and driver (:attr:`identified`)."""
        c = self.config
        if c.payload is None and (c.ft_bus or c.arm_bus):
            raise ConfigError(f"a hardware {'F/T sensor' if c.ft_bus else 'arm'} needs its identified payload: identify "
                              "it on the arm (forcelfd identify) and pass --payload FILE")
        if c.payload is None:
            self.identified, self.payload_source = self._identify(), "identified in simulation before teaching"
        else:
            given, self.payload_source = given_payload(c.payload)
            self.identified = given.check(task=c.task, serial=self.ft.serial, source=self.payload_source)
        return self.identified.params_for(self.ft.calibration, self.ft.bias)

    def _identify(self):
        """The lab's procedure on the simulated default: the container emptied, the arm driven
        through still poses on a simulated clock of its own (the session's starts at zero),
        the wrench read through the F/T node and driver.  The sensor's time runs on."""
        from ..calibrate import IdentifyConfig, identify_payload, truth_errors

        clock = SimClock(self.clock.period_ns)

        def step(t_ns: int) -> None:
            self.world.step()
            self._t_session_ns += clock.period_ns
            self._gauges.value = self.sensor.gauges(self.world.sample.wrench_sensor, self._t_session_ns)

        truth = {}

        def observe(i: int) -> None:  # the start pose, settled and empty: the true payload there
            if i == 0:
                drift = np.asarray(self.sensor.config.drift_per_s) * (self._t_session_ns * 1e-9)
                truth.update(pi=self.world.payload_params_true(), bias=drift - self.sensor.wrench(np.zeros(6)))

        self.runner.empty()
        clock.add_stepper(step)
        self._gauges.value = self.sensor.gauges(self.world.sample.wrench_sensor, self._t_session_ns)
        ident = identify_payload(self.ft, self.arm, clock, self.arm_model, self.config.identify or IdentifyConfig(),
                                 task=self.config.task, seed=self.config.seed, observe=observe)
        ident.summary["truth"] = truth_errors(ident, truth["pi"], truth["bias"] + self.ft.calibration.gauges_to_wrench(
            -self.ft.bias))
        return ident

    def metadata(self) -> dict:
        c = self.config
        design = c.filter.design()
        return {
            "task": self.runner.metadata() | {"seed": c.seed, "max_demo_s": c.max_demo_s, "tail_s": c.tail_s},
            "devices": device_metadata(self),
            "calibration": self.ft.calibration.to_dict() | {"host_bias_gauges": self.ft.bias.tolist()},
            "filter": c.filter.to_dict() | {"taps": list(map(float, design.taps))},
            "payload": self.payload.to_dict() | {"source": self.payload_source, "mode": "dynamic",
                                                 "identification": self.identified.summary},
            "teleop": teleop_metadata(self.teleop_config, c),
            "rendering": asdict(c.render),
            "safety": asdict(c.safety),
            "clock": {"kind": "wall" if c.realtime else "simulated", "period_ns": self.clock.period_ns,
                      "pipelined_io": c.pipelined_io} | self.wall_reference,
        }

    # -- per cycle --------------------------------------------------------------------
    def _advance(self, t_ns: int) -> None:
        """One period of the simulated world, the sensor model and the teacher."""
        self.world.step()
        self._t_session_ns += self.clock.period_ns  # sensor drift runs on session time, not host time
        self._gauges.value = self.sensor.gauges(self.world.sample.wrench_sensor, self._t_session_ns)
        self._teach()

    def _teach(self) -> None:
        if self.haptic_node is None:
            return
        h = self.runner.teacher_step()
        self._handle.value = (h.p_device_handle, h.R_device_handle, h.buttons)

    def _on_cycle(self, loop: Loop, rec) -> None:
        d = self._demo
        if d is None:
            return
        end = self.runner.check(self.config.max_demo_s, self.config.tail_s)
        if end is not None:
            self._finish(d, end)

    def _finish(self, d: dict, end: dict) -> None:
        self.loop.end_demo(**end)
        self.results.append({**d["labels"], "demo": d["index"], **end})
        if self._progress is not None:
            self._progress(len(self.results), len(self._schedule), self.results[-1])
        self._next_demo()

    def _next_demo(self) -> None:
        i = len(self.results)
        if i >= len(self._schedule):
            self._demo = None
            self.loop.request_stop("done")
            return
        labels = self._schedule[i]
        self.runner.start(labels)
        self._gauges.value = self.sensor.gauges(self.world.sample.wrench_sensor, self._t_session_ns)
        self._teach()
        self.loop.hold_at(self.world.sample.q)
        self._demo = {"index": i, "labels": labels}
        self.loop.begin_demo(i, **labels)

    # -- running ----------------------------------------------------------------------
    def record(self, n_demos: int, progress: Callable | None = None, max_cycles: int | None = None) -> dict:
        """Run ``n_demos`` demonstrations (the task's schedule); returns a summary dict.

        ``progress(done, total, result)`` is called after each demonstration.
        """
        if n_demos < 1:
            raise ConfigError(f"--demos must be at least 1, got {n_demos}")
        self._schedule = self.runner.schedule(n_demos)
        self._progress = progress
        self._demo = None
        self._next_demo()
        if self.capture is not None:
            self.capture.start()
        t0 = time.perf_counter()
        stats = self.loop.run(max_cycles=max_cycles)
        wall = time.perf_counter() - t0
        return {
            "demos": len(self.results),
            "successes": sum(r["success"] for r in self.results),
            "cycles": stats.cycles,
            "overruns": stats.overruns,
            "skipped": stats.skipped,
            "faults": stats.faults,
            "stopped_by": stats.stopped_by,
            "wall_s": round(wall, 3),
            "speed_x_realtime": round(stats.cycles * self.clock.period_ns * 1e-9 / wall, 2) if wall > 0 else None,
            "notes": list(self.clock.notes),
        }

    def close(self) -> dict:
        """Close the session file (summary and index) and disconnect every device, also when
        the file cannot be closed (its SessionError is raised after the devices are closed)."""
        try:
            return self.recorder.close()
        finally:
            run_closers(self._closers)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

