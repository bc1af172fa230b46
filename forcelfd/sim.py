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
  is the same.  The arm stays the simulated one (there is no hardware arm driver yet), and a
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

from .clock import SimClock, WallClock
from .errors import ConfigError
from .filters import FilterConfig
from .loop import Loop, Pipeline
from .payload import AccelerationEstimator, Compensator, PayloadParams
from .rendering import ForceRenderer, RenderConfig
from .robot import load_arm
from .safety import SafetyConfig, Supervisor
from .session import NullRecorder, SessionWriter
from .teleop import TeleopConfig, TeleopMapping, compiled_available

TASKS = ("ball-in-box", "pouring")
IK_CHOICES = ("auto", "python", "compiled")  # TeachConfig.ik
ACTIONS = {"ball-in-box": "dq_cmd", "pouring": "q_cmd"}  # what learning takes as the action (the paper)


@dataclass(frozen=True)
class TeachConfig:
    """One teaching session.

    ``task``: "ball-in-box" or "pouring".  ``realtime``: wall clock (else simulated clock).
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
    """

    task: str = "ball-in-box"
    realtime: bool = False
    ft_bus: str | None = None
    haptic_bus: str | None = None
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
        if self.task not in TASKS:
            raise ConfigError(f"unknown task {self.task!r}; choose one of {', '.join(TASKS)}")
        if self.ik not in IK_CHOICES:
            raise ConfigError(f"unknown teleop step {self.ik!r}; choose one of {', '.join(IK_CHOICES)}")
        if (self.ft_bus or self.haptic_bus) and not self.realtime:
            raise ConfigError("hardware buses need the wall clock: add --realtime")
        if self.threaded_nodes and not self.realtime:
            raise ConfigError("threaded simulated nodes need the wall clock (the simulated clock services them)")
        if self.rt_priority is not None and not 1 <= self.rt_priority <= 99:
            raise ConfigError(f"SCHED_FIFO priority must be 1-99, got {self.rt_priority}")
        if not (0 < self.max_demo_s <= 600) or not (0 <= self.tail_s <= 10):
            raise ConfigError(f"max_demo_s must be in (0, 600] and tail_s in [0, 10], got {self.max_demo_s}, {self.tail_s}")
        if not (isinstance(self.random_demos, int) and self.random_demos >= 0):
            raise ConfigError(f"random_demos must be an integer >= 0, got {self.random_demos!r}")
        if self.random_demos and self.task != "ball-in-box":
            raise ConfigError("random starts are a ball-in-box option (pouring starts from the fill level)")
        if self.starts:
            object.__setattr__(self, "starts", _check_starts(self.starts))  # frozen: normalised once
            if self.task != "ball-in-box":
                raise ConfigError("given starts are a ball-in-box option (pouring starts from the fill level)")
        _check_payload_config(self)


class _Latest:
    """A value handed from the stepper to a node (one reference swap: safe across threads)."""

    def __init__(self, value):
        self.value = value

    def get(self):
        return self.value


def demo_schedule(n_demos: int, positions=tuple(range(1, 11))) -> list:
    """The paper's order: ``n_demos`` split evenly over ``positions``, position by position."""
    if n_demos < 1:
        raise ConfigError(f"the training set needs at least one demonstration, got {n_demos}")
    positions = list(positions)
    per = -(-n_demos // len(positions))
    return [positions[i // per] for i in range(n_demos)]


def training_schedule(n_demos: int, positions, random_demos: int = 0, starts=()) -> list:
    """The demonstrations' starts: ``n_demos - random_demos - len(starts)`` split evenly over
    ``positions`` (:func:`demo_schedule`), then ``random_demos`` random starts, then the given
    ``starts`` ((x, y) m, as ``[x, y]`` lists: the session labels are JSON)."""
    if n_demos < 1:
        raise ConfigError(f"the training set needs at least one demonstration, got {n_demos}")
    if random_demos + len(starts) > n_demos:
        raise ConfigError(f"{random_demos} random and {len(starts)} given starts are more than the "
                          f"{n_demos} demonstrations; raise --demos")
    n_fixed = n_demos - random_demos - len(starts)
    fixed = demo_schedule(n_fixed, positions) if n_fixed else []
    return fixed + ["random"] * random_demos + [[float(x), float(y)] for x, y in starts]


def _check_starts(starts) -> tuple:
    """``starts`` as a tuple of (x, y) float pairs; ConfigError when they are not."""
    try:
        out = tuple((float(x), float(y)) for x, y in starts)
    except (TypeError, ValueError):
        raise ConfigError(f"starts must be (x, y) pairs in m, got {starts!r}") from None
    if not all(math.isfinite(v) for xy in out for v in xy):
        raise ConfigError(f"starts must be finite (x, y) pairs in m, got {starts!r}")
    return out


class BallInBoxRunner:
    """The ball-in-box task: world, scripted teacher, schedule of starts, end of a demonstration.

    A runner gives :class:`TeachSession` ``world``, ``schedule(n)``, ``start(labels)`` (reset
    the task for that demonstration; may add labels), ``teacher_step() -> HandleCommand``,
    ``check(max_s, tail_s)`` (None while the demonstration goes on, else its end labels),
    ``metadata()`` and ``empty()`` (the container without its contents, for identification).
    """

    name = "ball-in-box"

    @staticmethod
    def default_teleop() -> TeleopConfig:
        from .tasks.ball_in_box import recommended_teleop

        return recommended_teleop()  # more IK damping: home is the UR5 wrist singularity

    def __init__(self, teleop: TeleopConfig, seed: int):
        from .tasks.ball_in_box import initial_positions, make_world
        from .tasks.teacher import BallInBoxTeacher

        self.world, self.task = make_world()
        self.teacher = BallInBoxTeacher(teleop=teleop)
        self.n_positions = len(initial_positions(self.task.config))
        self.seed = seed
        self._t_success: int | None = None

    random_demos = 0  # make_runner sets it from TeachConfig.random_demos
    starts = ()  # and these from TeachConfig.starts

    def schedule(self, n_demos: int) -> list[dict]:
        """The paper's training set order: position 1 four times, then 2, ... (n_demos of them);
        with :attr:`random_demos` the last that many start at random positions instead, and
        with :attr:`starts` the very last ones at those (x, y)."""
        starts = training_schedule(n_demos, list(range(1, self.n_positions + 1)), min(self.random_demos, n_demos),
                                   self.starts)
        seeds = np.random.default_rng(self.seed).integers(0, 2**31 - 1, size=n_demos)
        return [{"task": self.name, "initial_position": p, "teacher_seed": int(s)} for p, s in zip(starts, seeds)]

    def start(self, labels: dict) -> None:
        self.task.set_start(labels["initial_position"])
        self.world.reset(seed=labels["teacher_seed"])
        self.teacher.reset(labels["teacher_seed"])
        self._t_success = None

    def teacher_step(self):
        from .tasks.rollout import ball_in_box_view

        return self.teacher.step(self.world.time_ns, ball_in_box_view(self.world, self.task))

    def check(self, max_s: float, tail_s: float) -> dict | None:
        """End ``tail_s`` after the ball has left the box (success), or at ``max_s``."""
        t = self.world.time_ns
        if self._t_success is None and self.task.ball_outside(self.world):
            self._t_success = t
        if self._t_success is not None and t - self._t_success >= tail_s * 1e9:
            return {"success": True, "duration_s": round(self._t_success * 1e-9, 4)}
        if t >= max_s * 1e9:
            return {"success": False, "duration_s": round(t * 1e-9, 4)}
        return None

    def metadata(self) -> dict:
        return {"name": self.name, "box": _jsonable(asdict(self.task.config)), "action": ACTIONS[self.name]}

    def empty(self) -> None:
        """Take the ball out (the container is identified empty): it rests on the floor out of
        the arm's reach until the next :meth:`start` puts it back."""
        import mujoco

        from .tasks.ball_in_box import BALL_BODY

        m, d = self.world.model, self.world.data
        joint = m.body_jntadr[m.body(BALL_BODY).id]
        a, v = m.jnt_qposadr[joint], m.jnt_dofadr[joint]
        d.qpos[a : a + 7] = (1.5, -1.5, self.task.config.ball_radius_m, 1.0, 0.0, 0.0, 0.0)
        d.qvel[v : v + 6] = 0.0
        mujoco.mj_forward(m, d)


class PouringRunner:
    """Pouring: bottles of four 100 ml drinks (the paper: three bottles, twelve demonstrations).

    A bottle starts full (a new packing drawn from its seed); between its drinks the glass is
    emptied and the bottle keeps its fluid, so each drink starts from a lower fill level
    (label ``fill_level``: drinks already poured from this bottle; ``fill_ml``: measured at
    the start).  A drink ends ``tail_s`` (at least 0.6 s) after the teacher is back at the
    start pose with no fluid in the air; it is a success when it poured 100 ml +/- 25 %.
    """

    name = "pouring"
    drinks_per_bottle = 4
    view_every = 10  # the eye takes a new view every 10 ms

    @staticmethod
    def default_teleop() -> TeleopConfig:
        return TeleopConfig()

    def __init__(self, teleop: TeleopConfig, seed: int):
        from .tasks.pouring import PouringTask
        from .tasks.pouring_teacher import PouringTeacher

        self.task = PouringTask()
        self.task.reset(seed=seed)
        self.world = self.task.world
        self.teacher = PouringTeacher(teleop=teleop, axis_world=self.world.sample.R_world_sensor[:, 2])
        self.seed = seed
        self._t0 = 0
        self._view = None
        self._t_done: int | None = None

    def schedule(self, n_demos: int) -> list[dict]:
        seeds = np.random.default_rng(self.seed).integers(0, 2**31 - 1, size=(n_demos, 2))
        k = self.drinks_per_bottle
        return [{"task": self.name, "bottle": i // k + 1, "fill_level": i % k, "teacher_seed": int(s[0]),
                 "bottle_seed": int(seeds[i - i % k][1])} for i, s in enumerate(seeds)]

    def start(self, labels: dict) -> None:
        if labels["fill_level"] == 0:
            self.task.reset(seed=labels["bottle_seed"])
        else:
            self.task.new_glass()
        labels["fill_ml"] = round(self.task.fill_ml, 2)
        self.teacher.reset(labels["teacher_seed"])
        self._t0 = self.world.time_ns
        self._t_done = None
        self._view = None

    def teacher_step(self):
        t = self.world.time_ns - self._t0  # the teacher's time restarts with each drink
        if self._view is None or (t // self.world.timestep_ns) % self.view_every == 0:
            self._view = (t, self.task.view())
        return self.teacher.step(t, self._view)

    def check(self, max_s: float, tail_s: float) -> dict | None:
        t = self.world.time_ns - self._t0
        if self.teacher.phase == "done" and self._t_done is None:
            self._t_done = t
        settled = self._t_done is not None and t - self._t_done >= max(tail_s, 0.6) * 1e9
        if not settled and t < max_s * 1e9:
            return None
        lv = self.task.levels()
        if settled and lv.in_flight_ml > 0 and t < max_s * 1e9:
            return None
        poured = lv.poured_ml
        ok = settled and abs(poured - 100.0) <= 25.0
        return {"success": bool(ok), "duration_s": round(t * 1e-9, 4), "poured_ml": round(poured, 2),
                "spilled_ml": round(lv.spilled_ml, 2)}

    def metadata(self) -> dict:
        return {"name": self.name, "drinks_per_bottle": self.drinks_per_bottle, "drink_ml": 100.0,
                "action": ACTIONS[self.name]}

    def empty(self) -> None:
        """The empty bottle at the start pose (it is identified empty); the first drink refills it."""
        self.task.reset(fill_ml=0.0, seed=self.seed)


def _check_payload_config(c: TeachConfig) -> None:
    from .calibrate import IdentifiedPayload, IdentifyConfig

    if c.payload is not None and not isinstance(c.payload, (str, Path, IdentifiedPayload)):
        raise ConfigError(f"payload must be a payload file path or an IdentifiedPayload, "
                          f"got {type(c.payload).__name__}")
    if c.identify is not None and not isinstance(c.identify, IdentifyConfig):
        raise ConfigError(f"identify must be an IdentifyConfig, got {type(c.identify).__name__}")


def teleop_metadata(teleop: TeleopConfig, c: TeachConfig) -> dict:
    """The session's ``teleop`` metadata: the mapping's config and the step that runs (``ik``)."""
    return _jsonable({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in asdict(teleop).items()}) \
        | {"ik": c.ik_step}


def _jsonable(d):
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


RUNNERS: dict[str, Callable] = {"ball-in-box": BallInBoxRunner, "pouring": PouringRunner}


def given_payload(payload):
    """(IdentifiedPayload, source) of ``TeachConfig.payload`` (a payload file path or an
    IdentifiedPayload); raises ConfigError for a bad file."""
    from .calibrate import IdentifiedPayload

    given = payload if isinstance(payload, IdentifiedPayload) else IdentifiedPayload.load(payload)
    return given, given.source or "the given payload"


def make_runner(c: "TeachConfig", teleop):
    """The task runner of ``c.task`` for ``teleop`` (a TeleopConfig), seeded with ``c.seed``, with
    ``c.random_demos`` random starts at the end of its schedule."""
    runner = RUNNERS[c.task](teleop, c.seed)
    runner.random_demos = c.random_demos
    if c.starts:
        for xy in c.starts:  # off the floor: refused now, before any demonstration
            runner.task.set_start(xy)
        runner.starts = c.starts
    return runner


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
                on_cycle=session._on_cycle, pipelined=c.pipelined_io, prefetch=c.prefetch)
    return pipeline, loop


class TeachSession:
    """Build everything for one session; :meth:`record` runs the demonstrations.

    ``out``: the session file path (None: record nothing, for benchmarks).
    Use as a context manager, or call :meth:`close` (disconnects, closes the file).
    """

    def __init__(self, config: TeachConfig, out: Path | None = None):
        self.config = c = config
        self.teleop_config = c.teleop or RUNNERS[c.task].default_teleop()
        self.runner = make_runner(c, self.teleop_config)
        self.world = self.runner.world
        self.clock = (WallClock(realtime=c.rt_priority is not None, priority=c.rt_priority or 80, cpu=c.cpu)
                      if c.realtime else SimClock())
        self._closers: list[Callable[[], None]] = []
        self.recorder = NullRecorder()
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
            self.recorder = SessionWriter(out, self.metadata(), block=not c.realtime)
        self.pipeline, self.loop = build_loop(self)
        self.clock.add_stepper(self._advance)

    def _build_sensing(self) -> None:
        from .tasks.sensor_model import SensorModel, SensorModelConfig
        from .tasks.world import SimArm

        self.sensor = SensorModel(config=SensorModelConfig(seed=self.config.seed))
        self.arm = SimArm(self.world)
        self.arm.connect()
        self._t_session_ns = 0
        self._gauges = _Latest(self.sensor.gauges(self.world.sample.wrench_sensor, 0))
        self._handle = _Latest((np.zeros(3), np.eye(3), 0))
        self._force_applied = _Latest(np.zeros(6))

    def _build_devices(self) -> None:
        from .devices import ATIFTConfig, ATIFTDriver, FaultInjector, HapticConfig, HapticDriver
        from .devices.sim_nodes import SimFTNode, SimHapticNode

        c = self.config
        clock_ns = self.clock.now_ns
        tag = f"{id(self):x}"  # private virtual channels: sessions in one process do not mix
        self.ft_faults = FaultInjector(seed=c.seed, rates=c.ft_fault_rates)
        self.haptic_faults = FaultInjector(seed=c.seed + 1)
        ft_cfg = ATIFTConfig(bus=c.ft_bus or f"virtual:ft-{tag}")
        hap_cfg = HapticConfig(bus=c.haptic_bus or f"virtual:haptic-{tag}")
        self.ft_node = self.haptic_node = None
        ft_bus = hap_bus = None
        if c.ft_bus is None:
            self.ft_node, ft_bus = self._node(SimFTNode, ft_cfg.bus.channel, gauge_source=self._gauges.get,
                                              faults=self.ft_faults)
        if c.haptic_bus is None:
            self.haptic_node, hap_bus = self._node(SimHapticNode, hap_cfg.bus.channel, pose_source=self._handle.get,
                                                   force_sink=self._set_force, faults=self.haptic_faults)
        self.ft = ATIFTDriver(ft_cfg, bus=ft_bus, clock_ns=clock_ns)
        self.haptic = HapticDriver(hap_cfg, bus=hap_bus, clock_ns=clock_ns)
        self.ft.connect()
        self._closers.append(self.ft.disconnect)
        self.haptic.connect()
        self._closers.append(self.haptic.disconnect)

    def _node(self, cls, channel: str, **kw):
        """A simulated node on ``channel``: serviced (in the caller's thread) or threaded."""
        import can

        from .devices import ServicedBus

        node_bus = can.Bus(interface="virtual", channel=channel)
        threaded = self.config.realtime if self.config.threaded_nodes is None else self.config.threaded_nodes
        if threaded:
            node = cls(node_bus, clock_ns=self.clock.now_ns, **kw).start()
            self._closers.append(node.close)
            return node, None
        host = ServicedBus(can.Bus(interface="virtual", channel=channel))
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
        if c.payload is None and c.ft_bus:
            raise ConfigError("a hardware F/T sensor needs its identified payload: identify it on the arm "
                              "(forcelfd identify) and pass --payload FILE")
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
        from .calibrate import IdentifyConfig, identify_payload, truth_errors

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
            "devices": {
                "ft": {"bus": str(self.ft.config.bus), "serial": self.ft.serial, "firmware": list(self.ft.firmware),
                       "simulated": c.ft_bus is None},
                "haptic": {"bus": str(self.haptic.config.bus), "node_id": self.haptic.config.node_id,
                           "force_limit_n": self.haptic.config.force_limit_n,
                           "torque_limit_nm": self.haptic.config.torque_limit_nm, "simulated": c.haptic_bus is None},
                "arm": {"kind": "simulated UR5 (MuJoCo)", "urdf": str(self.arm_model.urdf_path)},
            },
            "calibration": self.ft.calibration.to_dict() | {"host_bias_gauges": self.ft.bias.tolist()},
            "filter": c.filter.to_dict() | {"taps": list(map(float, design.taps))},
            "payload": self.payload.to_dict() | {"source": self.payload_source, "mode": "dynamic",
                                                 "identification": self.identified.summary},
            "teleop": teleop_metadata(self.teleop_config, c),
            "rendering": asdict(c.render),
            "safety": asdict(c.safety),
            "clock": {"kind": "wall" if c.realtime else "simulated", "period_ns": self.clock.period_ns,
                      "pipelined_io": c.pipelined_io},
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
            for close in reversed(self._closers):
                try:
                    close()
                except Exception:  # noqa: BLE001 - close the rest
                    pass
            self._closers.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

