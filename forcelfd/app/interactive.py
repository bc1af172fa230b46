"""Interactive teaching on the simulated default: the teleop loop with learners inside.

:class:`InteractiveSession` builds a :class:`forcelfd.app.teach.TeachSession` (the same loop,
devices, compensation, filter, safety and session file) and puts a
:class:`forcelfd.arbitration.ArbitratedSource` in the teleop mapping's place: the teacher
(through the mapping), the learners (:mod:`forcelfd.learners`: the policy's GMRa, an online
SOGP) and the default (hold) by confidence.  The scripted teacher watches every trial and
takes the handle by the task's rules (:meth:`forcelfd.task.Task.intervention`, with its
reaction delay), or, for a task without rules, one reaction delay after a demonstration
request, for ``steer_s``.  The renderer is wrapped in the request's cue
(:class:`forcelfd.arbitration.CueRenderer`).

Learning:

- **SOGP online**: every learning tick, the previous tick's input and what was executed over
  that tick (``ArbitrationConfig.learn_from``: the teacher's and the learners' actions) are
  queued and learned (at the tick on the simulated clock, in the slack on the wall clock).  It
  is first seeded with the training demonstrations when they are given.
- **On the wall clock** the learners' steps (GMRa's step and confidence, the SOGP's predict and
  confidence) run in the clock's slack before their tick's cycle
  (:meth:`forcelfd.control.PolicySource.prepare_tick`: the same tick from the same inputs),
  so the tick's cycle only applies them.
- **GMRa between trials**: the HMM warm-started and refitted on the demonstrations plus every
  correction so far (a stretch the teacher alone was in control of, its ramps left out;
  :mod:`forcelfd.refine` says why), then its confidence recalibrated on the
  same data; the next trial runs the refitted policy.  ``refit`` off: the policy stays.

Recorded in the session: in every cycle record, who is in control, the hand-over ramp's
weight and each learner's confidence (:func:`forcelfd.arbitration.record_fields`, written by
the loop's record filler: no I/O of its own); events ``control`` (each change of who is in
control, with the cycle), ``demo_request``, ``confidence`` (every learning tick: who is in control and each
learner's confidence), ``refit`` (between trials), and the metadata block ``teaching``.
:func:`forcelfd.teaching.teaching_profile` reads them back (``forcelfd inspect`` prints it).
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..arbitration import TEACHER, ArbitratedSource, ArbitrationConfig, CueRenderer, record_fields, source_name
from ..confidence import CalibrationConfig, LikelihoodConfidence
from ..control import PolicySource
from ..errors import ConfigError, ForceLfdWarning
from ..interfaces import HandleCommand
from ..learners import GMRaLearner, SOGPLearner, SOGPLearnerConfig
from ..registry import get_task
from ..task import jsonable
from ..teaching import teaching_profile  # noqa: F401 - re-exported: the session's reader
from .teach import TeachConfig, TeachSession, check_wall_clock_settings, names_hardware

LEARNERS = ("gmra", "sogp")


@dataclass(frozen=True)
class InteractiveConfig:
    """One teaching session with learners.

    ``task``: a registered task.  ``learners``: which act (``gmra``, ``sogp``, both).
    ``arbitration``, ``sogp``, ``calibration``: their configs.  ``refit``: refit GMRa between
    trials; ``refit_iter``: its EM iterations.  ``max_trial_s``: a trial's time limit.
    ``steer_s``: how long a teacher without task rules keeps the handle after a request.
    ``payload``: the container's payload file (None: identified first in simulation).
    ``correction_lag_s``: pair each of a correction's actions with the inputs that long before it
    (:func:`forcelfd.refine.corrections`; 0, the default: with the inputs of its own tick).
    ``seed_sogp``: the SOGP learns the training demonstrations first (False: it starts empty,
    confidence 0, and learns only from the session: seed 001's from-scratch teaching).
    ``teacher``: False: nobody takes the handle (the learners alone in closed loop; with
    ``ArbitrationConfig.default_confidence`` 0 the most confident learner always acts).
    ``dagger``: DAgger's rollouts (with ``teacher`` False): the scripted teacher watches the
    learners act and labels every learning tick with its own action there
    (:meth:`forcelfd.task.Task.expert`); each trial becomes a labelled demonstration
    (:attr:`InteractiveSession.labelled`) for retraining (:func:`forcelfd.dagger.retrain`).
    ``realtime``: the wall clock (a person at the handle), the SOGP's updates then in the
    clock's slack; the simulated devices in their own process
    (:class:`forcelfd.app.device_process.ProcessTeachSession`: world, scripted teacher and task
    runner there, the learners, the arbitration, the live view and the recording here), or
    with ``in_process`` answering from threads of the loop's process and the world stepped in the slack
    (``forcelfd.app.teach.TeachSession``'s wiring).  ``rt_priority``, ``cpu``: SCHED_FIFO and
    the CPU of the wall-clock loop.  ``live``: a port for the Foxglove live view
    (docs/live.md).  ``ft_bus``, ``haptic_bus``, ``arm_bus`` and ``ft_device``,
    ``haptic_device``, ``arm``: hardware devices (``forcelfd.app.teach.TeachConfig``'s; the wall
    clock, in this process).  With a hardware haptic device the person holding it is the
    teacher: its takeover button or a push past the deadband takes the arm, the request's cue is
    felt in its handle, and the scripted teacher's rules do not run."""

    task: str = "ball-in-box"
    learners: tuple = LEARNERS
    arbitration: ArbitrationConfig = field(default_factory=ArbitrationConfig)
    sogp: SOGPLearnerConfig = field(default_factory=SOGPLearnerConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    refit: bool = True
    refit_iter: int = 10
    correction_lag_s: float = 0.0
    max_trial_s: float = 20.0
    steer_s: float = 1.5
    payload: str | None = None
    seed_sogp: bool = True
    teacher: bool = True
    dagger: bool = False
    realtime: bool = False
    rt_priority: int | None = None
    cpu: int | None = None
    live: int | None = None
    in_process: bool = False
    ft_bus: str | None = None
    haptic_bus: str | None = None
    arm_bus: str | None = None
    ft_device: str = "ati-netcanoem"
    haptic_device: str = "canopen-haptic"
    arm: str = "sim-ur5"

    @property
    def hardware(self) -> bool:
        """Whether a hardware device is named (its bus)."""
        return names_hardware(self)

    @property
    def device_process(self) -> bool:
        """Whether the simulated devices run in their own process (the wall clock's default with
        the simulated devices; with hardware the loop's process opens them)."""
        return self.realtime and not self.in_process and not self.hardware

    def __post_init__(self):
        get_task(self.task)
        check_wall_clock_settings(self.realtime, self.rt_priority, self.cpu)
        if self.hardware and not self.realtime:
            raise ConfigError("hardware buses need the wall clock: add --realtime")
        if self.hardware and self.in_process:
            raise ConfigError("--in-process is for --realtime with the simulated devices: drop it with hardware buses")
        if self.in_process and not self.realtime:
            raise ConfigError("--in-process chooses the wall clock's wiring: add --realtime, or drop it")
        if self.dagger and self.device_process:
            raise ConfigError("--dagger's expert labels in the loop's process: with --realtime add --in-process")
        learners = tuple(self.learners)
        if not learners or any(n not in LEARNERS for n in learners) or len(set(learners)) != len(learners):
            raise ConfigError(f"learners must be distinct names of {', '.join(LEARNERS)}, got {self.learners!r}")
        object.__setattr__(self, "learners", learners)
        if not (isinstance(self.refit_iter, int) and self.refit_iter >= 1):
            raise ConfigError(f"refit_iter must be an integer >= 1, got {self.refit_iter!r}")
        if not (isinstance(self.correction_lag_s, (int, float)) and 0 <= self.correction_lag_s <= 1.0):
            raise ConfigError(f"correction_lag_s must be in [0, 1] s, got {self.correction_lag_s!r}")
        if not (0 < self.max_trial_s <= 600) or not self.steer_s > 0:
            raise ConfigError("max_trial_s must be in (0, 600] s and steer_s > 0")
        if self.dagger and self.teacher:
            raise ConfigError("DAgger's rollouts are the learners' alone: the teacher labels, it does not take the handle")


class SourceRequest:
    """A demonstration request as the in-process teacher knows it: the arbitration's own
    ``requesting`` flag (one process: the teacher's rules read the source)."""

    def __init__(self, source: ArbitratedSource):
        self.source = source

    def reset(self) -> None:
        pass

    def requesting(self, t_ns: int) -> bool:
        return self.source.requesting

    def answered(self) -> None:
        pass


class CueFeel:
    """A demonstration request as a hand on the handle knows it: the cue's vibration in the
    force the haptic device applies (in the device process: what came over the haptic bus).

    ``felt_force()``: the (6,) applied wrench, device frame; ``arbitration``: the cue's
    frequency, axis, length and repetition (:class:`forcelfd.arbitration.ArbitrationConfig`);
    ``amplitude_n``: the cue's force as rendered (its ``cue_force_n`` within the renderer's
    clamp); called once per ``dt_s``.  A lock-in at the cue's frequency over two of its periods
    on the force's change per sample along the cue's axis: a pulse is felt while that component
    is at least half the cue's amplitude and carries at least half the window's energy of the
    change (a step, as when the feedback force drops to zero at a release, spreads its energy
    over every frequency: about 2 / window of it at the cue's).  It is felt about one period
    (33 ms at 30 Hz) into a pulse.  A request stands from the first pulse felt until the hand
    takes the handle (:meth:`answered`; the next request needs a pulse felt after this one has
    faded) or no pulse was felt for a repetition and a pulse (``cue_every_s + cue_s``)."""

    def __init__(self, felt_force, arbitration: ArbitrationConfig, amplitude_n: float, dt_s: float = 1e-3):
        c = arbitration
        self._felt = felt_force
        self._axis = tuple(float(v) for v in c.cue_axis_device)
        self.window = n = max(4, int(round(2.0 / (c.cue_hz * dt_s))))
        self._w = 2.0 * math.pi * c.cue_hz * dt_s
        # a sine of amplitude A changes per sample by 2 sin(w / 2) A at the same frequency
        self._gain = 2.0 / (n * 2.0 * math.sin(self._w / 2.0))
        self._threshold = 0.5 * float(amplitude_n)
        self._forget_ns = int((c.cue_every_s + c.cue_s) * 1e9)
        self.reset()

    def reset(self) -> None:
        n = self.window
        self._c, self._s, self._e = [0.0] * n, [0.0] * n, [0.0] * n
        self._sc = self._ss = self._se = 0.0
        self._k = 0
        self._prev = None
        self._since = self._last = None
        self._armed = True
        self.felt = False

    def _update(self) -> bool:
        f = self._felt()
        a = self._axis
        x = float(f[0]) * a[0] + float(f[1]) * a[1] + float(f[2]) * a[2]
        d = 0.0 if self._prev is None else x - self._prev
        self._prev = x
        k, n = self._k, self.window
        i = k % n
        c, s = d * math.cos(self._w * k), d * math.sin(self._w * k)
        self._sc += c - self._c[i]
        self._ss += s - self._s[i]
        self._se += d * d - self._e[i]
        self._c[i], self._s[i], self._e[i] = c, s, d * d
        self._k = k + 1
        if i == n - 1:  # the running sums afresh once a window: no drift
            self._sc, self._ss, self._se = sum(self._c), sum(self._s), sum(self._e)
        power = self._sc * self._sc + self._ss * self._ss
        amplitude = math.sqrt(power) * self._gain
        # the component's share of the window's energy: |sum|^2 (2 / n) against sum d^2
        return amplitude >= self._threshold and 2.0 * power / n >= 0.5 * self._se

    def requesting(self, t_ns: int) -> bool:
        self.felt = felt = self._update()
        if not felt:
            self._armed = True
        elif self._armed:
            self._last = t_ns
            if self._since is None:
                self._since = t_ns
        if self._since is not None and t_ns - self._last > self._forget_ns:
            self._since = None
        return self._since is not None

    def answered(self) -> None:
        self._since = self._last = None
        self._armed = False


class RequestAnswer:
    """The generic intervention: take the handle one reaction delay after a demonstration
    request, keep it ``steer_s``."""

    def __init__(self, teacher, steer_s: float):
        self.delay_ns = int(getattr(teacher, "delay_ns", 200_000_000))
        self.steer_ns = int(steer_s * 1e9)
        self.reset()

    def reset(self) -> None:
        self._since = None
        self.reason = None

    def wants(self, t_ns: int, requested_ns, holding: bool) -> bool:
        if holding:
            keep = self._since is not None and t_ns - self._since < self.steer_ns
            if not keep:
                self._since = self.reason = None
            return keep
        if requested_ns is not None and t_ns - requested_ns >= self.delay_ns:
            self._since, self.reason = t_ns, "request"
            return True
        return False


class Absent:
    """No teacher: the hand never takes the handle (the learners alone in closed loop, with
    the default holding where they are unsure)."""

    reason = None

    def reset(self) -> None:
        pass

    def wants(self, t_ns: int, requested_ns, holding: bool) -> bool:
        return False


class Watching:
    """DAgger's teacher: never takes the handle; while the learners act its hand state follows
    what it sees (``expert.follow``), so its labels are decided from where they put the task."""

    reason = None

    def __init__(self, expert):
        self.expert = expert

    def reset(self) -> None:
        self.expert.reset()

    def wants(self, t_ns: int, requested_ns, holding: bool) -> bool:
        self.expert.follow()
        return False


class InteractiveRunner:
    """A task's trial runner whose teacher intervenes: its handle is the scripted teacher's
    while the intervention holds it, else a resting handle (nobody holds it).  ``request``:
    how the teacher knows of a demonstration request (:class:`SourceRequest` in one process,
    :class:`CueFeel` from the handle's force in the device process).  A trial's end labels
    gain its ``takeovers`` (:attr:`takeovers`: every trial's)."""

    def __init__(self, trials, request, intervention, before_trial=None):
        self.trials, self.request, self.intervention = trials, request, intervention
        self.world = trials.world
        self._before = before_trial
        self._still = HandleCommand(0, np.zeros(3), np.eye(3), 0)
        self._holding = False
        self._requested = None
        self.takeovers: list[dict] = []
        self._trial_takeovers = 0

    def __getattr__(self, name):  # schedule, metadata, empty, task, teacher ...: the trials'
        return getattr(self.trials, name)

    def start(self, labels: dict) -> None:
        if self._before is not None:
            self._before(labels)
        self.trials.start(labels)
        self.intervention.reset()
        self.request.reset()
        self._holding, self._requested = False, None
        self._trial_takeovers = len(self.takeovers)

    def check(self, max_s: float, tail_s: float) -> dict | None:
        end = self.trials.check(max_s, tail_s)
        return None if end is None else end | {"takeovers": self.takeovers[self._trial_takeovers:]}

    def teacher_step(self):
        t = self.world.time_ns
        if self.request.requesting(t):
            self._requested = t if self._requested is None else self._requested
        else:
            self._requested = None
        if self._holding and self._requested is not None:
            # a request felt while the hand holds the handle (the loop's default after a
            # supervisor fault) is answered by the holding: not by a grab once it lets go
            self.request.answered()
            self._requested = None
        holding = self.intervention.wants(t, self._requested, self._holding)  # before the hand moves
        if holding and not self._holding:
            teacher = getattr(self.trials.inner, "teacher", None)
            self.takeovers.append({
                "t_s": round(t * 1e-9, 3), "reason": getattr(self.intervention, "reason", None),
                "after_request_s": None if self._requested is None else round((t - self._requested) * 1e-9, 4),
                "reaction_delay_s": None if teacher is None else round(teacher.delay_ns * 1e-9, 4)})
            self.request.answered()
        self._holding = holding
        h = self.trials.inner.teacher_step()  # the teacher watches and moves its hand throughout
        return h if holding else self._still


@dataclass
class _NoStats:
    """The device process's share of a trial's statistics: none (they are the loop's)."""


class _SourceElsewhere:
    """The trial runner's command source in the device process, where it is not: the
    arbitration runs in the loop's process, which adds its statistics to each trial's end;
    nobody gives up (the teacher is there)."""

    gave_up = False
    q_target = None  # no stall rule in teaching (stall_s 0)
    stats = _NoStats()

    def new_trial(self) -> None:
        pass


def device_runner(runner, felt_force, task: str, teacher: bool, steer_s: float, arbitration: ArbitrationConfig,
                  cue_amplitude_n: float):
    """:class:`forcelfd.app.device_process.DeviceProcess`'s ``runner_hook`` of a teaching
    session: in the device process, the task's trials around ``runner`` with the intervening
    teacher (the task's rules, or :class:`RequestAnswer`; ``teacher`` False: :class:`Absent`),
    which knows of a demonstration request by the cue it feels in the handle's force
    (:class:`CueFeel` on ``felt_force``).  The trials' labels come with each start."""
    spec = get_task(task)
    trials = spec.trials(runner, _SourceElsewhere(), [], 0.0)
    rule = intervening_teacher(spec, runner, teacher, steer_s)
    return InteractiveRunner(trials, CueFeel(felt_force, arbitration, cue_amplitude_n), rule)


def intervening_teacher(spec, runner, teacher: bool, steer_s: float, expert=None):
    """When the scripted teacher takes the handle: the task's rules (``Task.intervention``),
    :class:`RequestAnswer` for a task without any, :class:`Absent` with no ``teacher``, and
    :class:`Watching` ``expert`` for DAgger's rollouts."""
    rule = spec.intervention(runner) if teacher else Absent()
    if expert is not None:
        rule = Watching(expert)
    return RequestAnswer(getattr(runner, "teacher", None), steer_s) if rule is None else rule


class InteractiveSession:
    """Trials of teaching with learners (module docstring).

    ``policy``: a policy file's path; ``demos``: the session files it was trained on (None:
    no SOGP seeding, no GMRa refit, and GMRa's confidence calibrated on what the policy
    itself generates: refused, give them); ``seed``; ``out``: the session file (path or a
    reserved ``OutputFile``; None: not recorded).  Use as a context manager."""

    def __init__(self, policy: str, demos, config: InteractiveConfig = InteractiveConfig(), seed: int = 0,
                 out=None):
        from ..dataset import DatasetConfig, load_sessions
        from ..policy import Policy
        from ..refine import training_arrays

        self.config, self.seed = config, seed
        self.policy = p = Policy.load(policy, task=config.task)
        if not demos:
            raise ConfigError("give the policy's training sessions (--demos): the confidence is calibrated on them")
        settings = dict(p.training.get("dataset") or {"task": p.task})
        self.dataset_config = DatasetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in settings.items()})
        self.dataset = load_sessions(demos, self.dataset_config)
        _warn_unless_trained_on(p, policy, self.dataset.sessions)
        self.Xs, self.Ys = training_arrays(p, self.dataset)
        self.labelled: list = []  # DAgger: one labelled demonstration (DemoData) per trial
        self.corrections: list = []  # (X, Y) per correction
        self._refitted_on = 0  # corrections the last refit saw
        self.refits: list[dict] = []
        t0 = time.perf_counter()
        conf = LikelihoodConfidence.fit(p, self.Xs, config.calibration)
        self.task = get_task(config.task)
        self.session = s = self._teach_session(config, seed, out)
        self.learners, controllers = {}, []
        for name in config.learners:
            if name == "gmra":
                ctrl = GMRaLearner(p, conf)
            else:
                ctrl = SOGPLearner(p, config.sogp)
                if config.seed_sogp:
                    ctrl.seed(self.Xs, self.Ys)
            self.learners[name] = ctrl
            controllers.append(ctrl)
        self.setup_s = round(time.perf_counter() - t0, 3)
        hold_off = _NoHold(self.task.workspace_rad)
        sources = [PolicySource(c, s.arm_model, s.teleop_config, hold_off, s.pipeline.R_world_sensor)
                   for c in controllers]
        self.source = ArbitratedSource(s.pipeline.teleop, sources, config.arbitration, names=config.learners,
                                       on_event=self._event)
        s.pipeline.teleop = self.source
        s.loop.add_record_filler(self.source.record_filler)  # who is in control, every cycle
        sup = s.pipeline.supervisor
        s.pipeline.renderer = CueRenderer(s.pipeline.renderer, self.source, lambda: s.loop.t_ns,
                                          ok=lambda: sup.state == 0)
        self.expert = None
        if config.dagger:
            self.expert = self.task.expert(s.runner, s.arm_model, s.teleop_config)
            if self.expert is None:
                raise ConfigError(f"{config.task} has no expert to label DAgger's rollouts (Task.expert)")
            self._label_dt_s = 1.0 / controllers[0].rate_hz
        self._label = np.full(6, np.nan)
        s.loop.add_cycle_listener(self._cycle)
        self.source.add_learning_listener(self._learn)
        sources[0].add_tick_listener(self._tick)  # after the arbitration's own listener
        self._sogp = self.learners.get("sogp")
        if hasattr(s.clock, "add_slack_task"):  # the wall clock: the learners' steps in the slack before their tick
            for src in sources:
                s.clock.add_slack_task(src.prepare_tick)
        self._slack = self._sogp is not None and hasattr(s.clock, "add_slack_task")
        if self._slack:
            s.clock.add_slack_task(self._sogp.learn_pending)
        self._confidences: collections.deque = collections.deque()  # (t_ns, source, confidences) per tick
        self._slack_events = hasattr(s.clock, "add_slack_task")
        if self._slack_events:
            s.clock.add_slack_task(self.write_confidences)
        s.recorder.add_metadata("teaching", self._metadata(demos, conf))
        self._rows = None
        self.runner = None
        if config.device_process:
            s.add_demo_listener(self)  # before_start, begun, ended: the loop's share of each trial

    def _teach_session(self, config: InteractiveConfig, seed: int, out):
        """The loop's session: a TeachSession, or on the wall clock by default the devices,
        world, teacher and trials in a device process (the intervening teacher there)."""
        tc = TeachConfig(task=config.task, seed=seed, max_demo_s=config.max_trial_s, tail_s=0.0,
                         payload=config.payload, record_fields=record_fields(config.learners),
                         realtime=config.realtime, rt_priority=config.rt_priority, cpu=config.cpu, live=config.live,
                         ft_bus=config.ft_bus, haptic_bus=config.haptic_bus, arm_bus=config.arm_bus,
                         ft_device=config.ft_device, haptic_device=config.haptic_device, arm=config.arm)
        if not config.device_process:
            return TeachSession(tc, out)
        from .device_process import ProcessTeachSession

        arb = config.arbitration
        amplitude = min(arb.cue_force_n, tc.render.max_force_n)  # as CueRenderer renders it
        hook = (device_runner, config.task, config.teacher, config.steer_s, arb, amplitude)
        return ProcessTeachSession(tc, out, runner_hook=hook)

    # -- hooks ---------------------------------------------------------------------------
    def _event(self, kind: str, **labels) -> None:
        self.session.recorder.event(kind, t_ns=self.session.loop.t_ns, **labels)

    def _tick(self, source, info) -> None:
        if self.expert is not None:  # what the teacher would do from here, over the next tick
            self._label = self.expert.label(info.q, self._label_dt_s)
        a = self.source
        self._confidences.append((self.session.loop.t_ns, a.source, tuple(a.confidences)))

    def write_confidences(self, until_ns: int | None = None) -> int:
        """The ticks' ``confidence`` events, queued by the tick (who was in control and each
        learner's confidence then, at the tick's time): all (``until_ns`` None: on the
        simulated clock after the tick's cycle, a cycle listener), else while
        ``time.monotonic_ns()`` is before ``until_ns`` (a slack task on the wall clock); either
        way the tick's cycle only appends to the queue, so its compute stage does not encode
        events."""
        q, a, n = self._confidences, self.source, 0
        while q and (until_ns is None or time.monotonic_ns() < until_ns):
            t_ns, src, confs = q.popleft()
            self.session.recorder.event("confidence", t_ns=t_ns, source=source_name(src, a.names),
                                        **{k: None if c is None else round(float(c), 4) for k, c in zip(a.names, confs)})
            n += 1
        return n

    def _learn(self, x, y, who, q) -> None:
        if self._sogp is not None:
            self._sogp.learn(x, y)
            if not self._slack:
                self._sogp.learn_pending()

    def _cycle(self, loop, rec) -> None:
        if self._confidences and not self._slack_events:  # the simulated clock: after the cycle's stages
            self.write_confidences()
        self.source.observe(rec["wrench_ext"], rec["q"])
        r = self._rows
        if r is None or r["n"] >= len(r["t"]) or loop.demo < 0:  # between trials (device process): no one's
            return
        i = r["n"]
        r["t"][i] = rec["t_ns"]
        r["w"][i], r["q"][i], r["qc"][i] = rec["wrench_ext"], rec["q"], rec["q_cmd"]
        if self.expert is not None:
            r["lab"][i] = self._label
        a = self.source
        r["src"][i] = a.source if a.blend >= 1.0 else -1  # a ramp's cycles are no one's alone
        r["n"] = i + 1

    def _before_trial(self, labels: dict) -> None:
        """Between trials: keep the last trial's corrections, refit GMRa, start a new record."""
        if self._rows is not None and self.expert is not None:
            self._keep_labelled()
        if self._rows is not None:
            self._keep_corrections()
            new = len(self.corrections) > self._refitted_on  # nothing new: the same fit again
            if self.config.refit and "gmra" in self.learners and new:
                self._refit()
        n = int(self.config.max_trial_s * 1000) + 2000
        self._rows = {"n": 0, "t": np.zeros(n, np.int64), "w": np.zeros((n, 6)), "q": np.zeros((n, 6)),
                      "qc": np.zeros((n, 6)), "src": np.zeros(n, np.int8),
                      "lab": np.zeros((n if self.expert is not None else 0, 6))}
        self._label = np.full(6, np.nan)

    def _keep_corrections(self) -> None:
        from ..refine import corrections, training_arrays
        from ..dataset import make_dataset

        r = self._rows
        n = r["n"]
        demos = corrections(r["t"][:n], r["w"][:n], r["q"][:n], r["qc"][:n], r["src"][:n] == TEACHER,
                            self.dataset_config, lag_s=self.config.correction_lag_s)
        if demos:
            Xs, Ys = training_arrays(self.policy, make_dataset(demos, self.dataset_config))
            self.corrections.extend(zip(Xs, Ys))

    def _keep_labelled(self) -> None:
        """DAgger: the trial as a demonstration whose actions are the teacher's labels."""
        from ..dagger import labelled_demo

        r = self._rows
        n = r["n"]
        if n < 2:
            return
        d = labelled_demo(r["t"][:n], {"wrench_ext": r["w"][:n], "q": r["q"][:n], "q_cmd": r["qc"][:n]},
                          r["lab"][:n], self.dataset_config, len(self.labelled))
        if d is not None:
            self.labelled.append(d)

    def _refit(self) -> None:
        from ..refine import refit_policy

        t0 = time.perf_counter()
        Xs = self.Xs + [c[0] for c in self.corrections]
        Ys = self.Ys + [c[1] for c in self.corrections]
        try:
            policy, info = refit_policy(self.policy, Xs, Ys, n_iter=self.config.refit_iter, seed=self.seed)
        except Exception as err:  # noqa: BLE001 - a failed refit keeps the policy; the session goes on
            self._event("refit", ok=False, error=str(err)[:200])
            return
        conf = LikelihoodConfidence.fit(policy, Xs, self.config.calibration)
        self.learners["gmra"].replace(policy, conf)
        self._refitted_on = len(self.corrections)
        self.policy = policy
        info = info | {"ok": True, "corrections": len(self.corrections), "wall_s": round(time.perf_counter() - t0, 3)}
        self.refits.append(info)
        self._event("refit", **info)

    def _metadata(self, demos, conf) -> dict:
        c = self.config
        return jsonable({
            "learners": list(c.learners), "arbitration": jsonable(asdict(c.arbitration)),
            "sogp": asdict(c.sogp), "sogp_seeded": c.seed_sogp, "teacher": c.teacher and not c.haptic_bus,
            "person_at_the_handle": bool(c.haptic_bus), "calibration": conf.calibration.to_dict(), "refit": c.refit,
            "refit_iter": c.refit_iter, "correction_lag_s": c.correction_lag_s, "demos": [str(d) for d in demos], "policy_task": self.policy.task,
            "training_sequences": len(self.Xs), "training_samples": int(sum(len(x) for x in self.Xs)),
        })

    # -- running -------------------------------------------------------------------------
    def trials(self, starts, seeds, progress=None, max_cycles: int | None = None) -> list[dict]:
        """One trial per ``(start, seed)`` (the task's ``start_label``); returns the results,
        each with the teaching statistics and the teacher's takeovers.  ``max_cycles``: stop
        the loop after that many cycles (the trial then running is not among the results)."""
        task = self.task
        labels = [{"task": task.name, **task.trial_labels(st, k), "trial": i} for i, (st, k) in enumerate(zip(starts, seeds))]
        s = self.session
        if self.config.device_process:  # the trials run in the device process, this process hears of each
            s.record(len(labels), progress=progress, max_cycles=max_cycles, schedule=labels)
            return self._results()
        trials = task.trials(s.runner, self.source, labels, 0.0)
        rule = intervening_teacher(task, s.runner, self.config.teacher, self.config.steer_s, self.expert)
        self.runner = InteractiveRunner(trials, SourceRequest(self.source), rule, self._before_trial)
        s.runner = self.runner
        s.record(len(labels), progress=progress, max_cycles=max_cycles)
        return self._results()

    def _results(self) -> list[dict]:
        self.write_confidences()  # what the slack had not written yet
        self._before_trial({})  # the last trial's corrections too
        out = []
        for r in self.session.results:
            r = dict(r)
            r.pop("teacher_seed", None)
            out.append(r)
        return out

    @property
    def takeovers(self) -> list[dict]:
        """Every trial's teacher takeovers so far, in order (world time ``t_s``, ``reason``,
        ``after_request_s``: since the request was known to the teacher, ``reaction_delay_s``)."""
        return [t for r in self.session.results for t in r.get("takeovers", ())]

    # -- the device process's trials, as this process sees them (ProcessTeachSession) ----
    def before_start(self, labels: dict) -> None:
        """Between two trials, before the next starts in the device process: keep the last
        one's corrections and refit GMRa (the loop runs on meanwhile)."""
        self._before_trial(labels)

    def begun(self, index: int, labels: dict) -> None:
        self.source.new_trial()  # the trial runner's start, in this process

    def ended(self, end: dict) -> dict:
        return asdict(self.source.stats)  # what the trial runner adds to its end, in this process

    def save_policy(self, path) -> None:
        """Write the (refitted) GMRa policy."""
        self.policy.save(path)

    def close(self) -> dict:
        self.write_confidences()
        return self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


@dataclass(frozen=True)
class _NoHold:
    """What a PolicySource reads of replay's settings, with its confidence hold off (the
    arbitration decides instead)."""

    workspace_rad: float
    confidence_threshold: float = 0.0
    hold_after_s: float = 1.0
    give_up_s: float = 1e9


__all__ = ["CueFeel", "InteractiveConfig", "InteractiveRunner", "InteractiveSession", "LEARNERS", "RequestAnswer",
           "SourceRequest", "Watching", "device_runner", "teaching_profile"]


def _warn_unless_trained_on(policy, name, sessions) -> None:
    """A warning when the demonstrations given are not all the sessions ``policy`` was trained
    on (by SHA-256, as the policy records them): the confidence is then calibrated, and the
    refits trained, on other data than the policy's."""
    import warnings

    given = {s["sha256"] for s in sessions}
    missing = [s.get("file", "?") for s in policy.sessions if s.get("sha256") and s["sha256"] not in given]
    if missing:
        warnings.warn(f"the demonstrations given are not all the sessions {name} was trained on (not given: "
                      f"{', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''}); the confidence is calibrated, "
                      "and the refits trained, on the ones given", ForceLfdWarning, stacklevel=3)
