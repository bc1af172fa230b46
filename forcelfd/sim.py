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
from .teleop import TeleopConfig, TeleopMapping

TASKS = ("ball-in-box", "pouring")
ACTIONS = {"ball-in-box": "dq_cmd", "pouring": "q_cmd"}  # what learning takes as the action (the paper)


@dataclass(frozen=True)
class TeachConfig:
    """One teaching session.

    ``task``: "ball-in-box" or "pouring".  ``realtime``: wall clock (else simulated clock).
    ``ft_bus`` / ``haptic_bus``: "INTERFACE:CHANNEL" of hardware, None = simulated node.
    ``seed``: everything random (world resets, sensor noise, teacher, faults).
    ``max_demo_s``: a demonstration that has not succeeded by then ends unsuccessful;
    ``tail_s``: how long a demonstration goes on after success.
    ``ft_fault_rates``: random fault rates of the simulated F/T node (FaultInjector kinds).
    ``rt_priority`` / ``cpu``: with the wall clock, SCHED_FIFO priority and CPU to pin to.
    ``threaded_nodes``: simulated nodes answer from their own threads (as hardware does);
    None = only under the wall clock.  Serviced nodes under the wall clock put the device
    side's work into the loop thread (no GIL hand-offs; ``forcelfd bench loop`` runs both).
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
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    ft_fault_rates: dict = field(default_factory=dict)
    rt_priority: int | None = None
    cpu: int | None = None
    threaded_nodes: bool | None = None

    def __post_init__(self):
        if self.task not in TASKS:
            raise ConfigError(f"unknown task {self.task!r}; choose one of {', '.join(TASKS)}")
        if (self.ft_bus or self.haptic_bus) and not self.realtime:
            raise ConfigError("hardware buses need the wall clock: add --realtime")
        if self.threaded_nodes and not self.realtime:
            raise ConfigError("threaded simulated nodes need the wall clock (the simulated clock services them)")
        if self.rt_priority is not None and not 1 <= self.rt_priority <= 99:
            raise ConfigError(f"SCHED_FIFO priority must be 1-99, got {self.rt_priority}")
        if not (0 < self.max_demo_s <= 600) or not (0 <= self.tail_s <= 10):
            raise ConfigError(f"max_demo_s must be in (0, 600] and tail_s in [0, 10], got {self.max_demo_s}, {self.tail_s}")


class _Latest:
    """A value handed from the stepper to a node (one reference swap: safe across threads)."""

    def __init__(self, value):
        self.value = value

    def get(self):
        return self.value


class BallInBoxRunner:
    """The ball-in-box task: world, scripted teacher, schedule of starts and success."""

    name = "ball-in-box"

    def __init__(self, teleop: TeleopConfig, seed: int):
        from .tasks.ball_in_box import initial_positions, make_world
        from .tasks.teacher import BallInBoxTeacher

        self.world, self.task = make_world()
        self.teacher = BallInBoxTeacher(teleop=teleop)
        self.n_positions = len(initial_positions(self.task.config))
        self.seed = seed

    def schedule(self, n_demos: int) -> list[dict]:
        """The paper's training set order: position 1 four times, then 2, ... (n_demos of them)."""
        if n_demos < 1:
            raise ConfigError(f"--demos must be at least 1, got {n_demos}")
        per = max(1, -(-n_demos // self.n_positions))
        seeds = np.random.default_rng(self.seed).integers(0, 2**31 - 1, size=n_demos)
        return [{"task": self.name, "initial_position": i // per % self.n_positions + 1, "teacher_seed": int(s)}
                for i, s in enumerate(seeds)]

    def start(self, labels: dict) -> None:
        self.task.set_start(labels["initial_position"])
        self.world.reset(seed=labels["teacher_seed"])
        self.teacher.reset(labels["teacher_seed"])

    def view(self):
        from .tasks.rollout import _view

        return _view(self.world, self.task)

    def success(self) -> bool:
        return self.task.ball_outside(self.world)

    def metadata(self) -> dict:
        return {"name": self.name, "box": _jsonable(asdict(self.task.config)), "action": ACTIONS[self.name]}


def _jsonable(d):
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


RUNNERS: dict[str, Callable] = {"ball-in-box": BallInBoxRunner}


class TeachSession:
    """Build everything for one session; :meth:`record` runs the demonstrations.

    ``out``: the session file path (None: record nothing, for benchmarks).
    Use as a context manager, or call :meth:`close` (disconnects, closes the file).
    """

    def __init__(self, config: TeachConfig, out: Path | None = None):
        self.config = c = config
        if c.task not in RUNNERS:
            raise ConfigError(f"task {c.task!r} has no scripted teacher yet; use --task ball-in-box")
        self.runner = RUNNERS[c.task](c.teleop, c.seed)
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
        self.pipeline = Pipeline(
            arm_model=self.arm_model,
            teleop=TeleopMapping(self.arm_model, c.teleop),
            compensator=Compensator(self.arm_model, self.payload, "dynamic"),
            accel=AccelerationEstimator(self.arm_model.model.nv),
            fir=c.filter.streaming(12),
            renderer=ForceRenderer(c.render),
            supervisor=Supervisor(self.arm_model.q_lower, self.arm_model.q_upper, self.arm_model.dq_max, c.safety,
                                  on_event=self.recorder.event),
        )
        self.loop = Loop(self.clock, self.ft, self.haptic, self.arm, self.pipeline, self.recorder, on_cycle=self._on_cycle)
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
        unloaded offset: what a lab identifies before teaching (``forcelfd.payload.identify``).
        The simulated default takes both from the model instead of identifying them."""
        pi = self.world.payload_params_true()
        bias = self.sensor.wrench(np.zeros(6))  # tared host reading of zero gauges = -offset
        return PayloadParams(pi=pi, bias=-bias)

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
            "payload": self.payload.to_dict() | {"source": "simulation model (not identified)", "mode": "dynamic"},
            "teleop": _jsonable({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in asdict(c.teleop).items()}),
            "rendering": asdict(c.render),
            "safety": asdict(c.safety),
            "clock": {"kind": "wall" if c.realtime else "simulated", "period_ns": self.clock.period_ns},
        }

    # -- per cycle --------------------------------------------------------------------
    def _advance(self, t_ns: int) -> None:
        """One period of the simulated world, the sensor model and the teacher."""
        self.world.step()
        self._t_session_ns += self.clock.period_ns  # sensor drift runs on session time, not host time
        self._gauges.value = self.sensor.gauges(self.world.sample.wrench_sensor, self._t_session_ns)
        self._teach(self.world.time_ns)

    def _teach(self, t_world_ns: int) -> None:
        if self.haptic_node is None:
            return
        h = self.runner.teacher.step(t_world_ns, self.runner.view())
        self._handle.value = (h.p_device_handle, h.R_device_handle, h.buttons)

    def _on_cycle(self, loop: Loop, rec) -> None:
        d = self._demo
        if d is None:
            return
        t = self.world.time_ns
        if d["t_success"] is None and self.runner.success():
            d["t_success"] = t
        done_ok = d["t_success"] is not None and t - d["t_success"] >= self.config.tail_s * 1e9
        if done_ok or t >= self.config.max_demo_s * 1e9:
            self._finish(d, bool(d["t_success"] is not None))

    def _finish(self, d: dict, success: bool) -> None:
        dur = (self.world.time_ns if d["t_success"] is None else d["t_success"]) * 1e-9
        self.loop.end_demo(success=success, duration_s=round(dur, 4))
        self.results.append({**d["labels"], "demo": d["index"], "success": success, "duration_s": dur})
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
        self._teach(self.world.time_ns)
        self.loop.hold_at(self.world.sample.q)
        self._demo = {"index": i, "labels": labels, "t_success": None}
        self.loop.begin_demo(i, **labels)

    # -- running ----------------------------------------------------------------------
    def record(self, n_demos: int, progress: Callable | None = None, max_cycles: int | None = None) -> dict:
        """Run ``n_demos`` demonstrations (the task's schedule); returns a summary dict.

        ``progress(done, total, result)`` is called after each demonstration.
        """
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
        """Close the session file (summary and index) and disconnect every device."""
        summary = self.recorder.close()
        for close in reversed(self._closers):
            try:
                close()
            except Exception:  # noqa: BLE001 - close the rest
                pass
        self._closers.clear()
        return summary

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

