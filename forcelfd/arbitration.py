"""Confidence arbitration of a teaching session: teacher, learners and a default in one loop.

Grollman and Jenkins' "dogged learning" (seeds 000 and 001, ``../shared/papers/``): every
source gives an action and a confidence, and the most confident one acts.  Here a source is a
command source of the 1 kHz loop (what ``pipeline.teleop`` is: ``step(handle, q)``):

- **teacher**: the teleop mapping (``forcelfd.teleop.TeleopMapping``), confidence
  ``teacher_confidence`` (1.0) while present, 0 while absent.  Present = the handle's
  takeover button (``takeover_bit``, the clutch by default) is held, or the hand pushes the
  handle past ``push_deadband_n``: the device holds a free handle where it was left with a
  virtual spring of ``handle_stiffness_n_m``, so the hand's force is that stiffness times the
  handle's displacement from there.  A push alone engages the mapping as the clutch does.
- **learners**: one or more ``forcelfd.control.PolicySource`` (a controller ticking at its
  rate and interpolated at 1 kHz), each confidence from its controller
  (:mod:`forcelfd.confidence`).
- **default**: holds the arm where it took over (the self-protecting null action), confidence
  ``default_confidence`` (0.1).

:class:`Arbitrator` decides per cycle (seed 001's Table I): teacher present -> teacher;
else the most confident learner if its confidence is at least the default's; else the default,
which requests a demonstration (an event, and a cue on the haptic device:
:class:`CueRenderer`).  A learner or the default keeps control for at least ``min_dwell_s``
before another of them takes it (the teacher takes over at once), so a confidence hovering at
the default's does not switch the arm every tick.

**Hand-overs ramp**: the incoming source starts from the arm's current command (its state is
reset there) and each cycle's step of the command is the blend ``(1 - w) dq_out + w dq_in`` of
the two sources' steps, ``w`` a smoothstep ``3 s^2 - 2 s^3`` over ``blend_s``: the command is
continuous, and its velocity changes per cycle by at most ``1.5 |v_in - v_out| dt / blend_s``
plus the sources' own changes (tested; a switch without the ramp changes it by
``|v_in - v_out|`` in one cycle).  Blending steps rather than positions never drags the arm
back to where the incoming source was reset (a position blend towards a teacher who grabbed
the handle of a moving arm pulls the arm back by up to 0.7 times its speed).  After the ramp
a learner's own target is moved onto the command (``PolicySource.sync``: a next-target learner
acts on absolute targets); the teacher's mapping keeps the small offset the ramp left, as a
clutch re-index would.

:class:`ArbitratedSource` is told nothing about tasks: it takes the sources and the hooks.
``on_event(kind, **labels)`` receives ``control`` (every change of source, with the cycle) and
``demo_request``; :meth:`ArbitratedSource.add_learning_listener` is told, at every learning
tick, the previous tick's input, what was executed over that tick and who executed it: what an
online learner learns from.  Per cycle the arbitration costs a button test, a 3-vector norm
and the learners' interpolation: between the learners' ticks the confidences do not change, so
a decision that kept the source in control is not evaluated again (``Arbitrator.decide``'s
``changed``), and a ramp's weights are computed once; the teleop mapping runs only while the
teacher is present or being blended.  numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .control import SourceCommand
from .errors import ConfigError, check_number
from .interfaces import HandleCommand

TEACHER, DEFAULT = 0, 1  # source codes; learner k is 2 + k
SOURCE_NAMES = ("teacher", "default")
LEARN_FROM = ("teacher", "learner", "default")


def source_name(code: int, learner_names=()) -> str:
    """``teacher``, ``default`` or the learner's name (``learner<k>`` without names)."""
    if code < 2:
        return SOURCE_NAMES[code]
    k = code - 2
    return learner_names[k] if k < len(learner_names) else f"learner{k}"


CONTROL_FIELD, BLEND_FIELD = "control", "control_blend"


def confidence_field(name: str) -> str:
    """The cycle field of learner ``name``'s confidence."""
    return f"confidence_{name}"


def record_fields(learner_names) -> tuple:
    """The teaching session's per-cycle fields (``forcelfd.session.cycle_fields``): who is in
    control (``control``: 0 teacher, 1 default, 2 + k learner k), the incoming source's weight
    while a hand-over ramps (``control_blend``, 1 otherwise) and each learner's latest
    confidence (``confidence_NAME``, NaN before its first tick).
    :meth:`ArbitratedSource.record_filler` writes them."""
    names = tuple(learner_names)
    codes = ", ".join(f"{2 + k} {n}" for k, n in enumerate(names))
    out = [(CONTROL_FIELD, "int8", 1, f"who is in control: 0 teacher, 1 default, {codes}".rstrip(", ")),
           (BLEND_FIELD, "float32", 1, "incoming source's weight during a hand-over ramp, 1 otherwise")]
    out += [(confidence_field(n), "float32", 1, f"learner {n}'s latest confidence in [0, 1], NaN before its first tick")
            for n in names]
    return tuple(out)


@dataclass(frozen=True)
class ArbitrationConfig:
    """Arbitration settings (SI units).

    ``teacher_confidence`` / ``default_confidence``: seed 001's 100 % and 10 %.
    ``blend_s``: hand-over ramp (0: switch at once).  ``min_dwell_s``: a learner or the default
    keeps control at least this long.  ``takeover_bit``: the handle button that means the
    teacher is present (0, the clutch).  ``push_deadband_n``: the hand's force on a free handle
    above which the teacher takes over; ``handle_stiffness_n_m``: the spring the device holds a
    free handle with (the force is this times the displacement).  ``cue_force_n``,
    ``cue_s``, ``cue_hz``: the demonstration request's pulse on the handle (a sine along
    ``cue_axis_device``, never beyond the renderer's clamp), repeated every ``cue_every_s``
    while the default holds; the request comes once the default has held ``request_after_s``.
    ``learner_margin``: a learner takes over from another learner only when more confident by
    this much (seed 001 has one learner; two of similar confidence would otherwise trade the
    arm every ``min_dwell_s``, each hand-over ramping between two opinions)
    (a trial's first cycles, before the learners' first tick, are the default's).  ``learn_from``: whose executed actions the online learners learn
    from (``teacher``, ``learner``, ``default``); the default's hold is left out by default,
    as learning the null action wherever the learner was unsure would teach it to stop there.
    """

    teacher_confidence: float = 1.0
    default_confidence: float = 0.1
    blend_s: float = 0.3
    min_dwell_s: float = 0.2
    takeover_bit: int = 0
    push_deadband_n: float = 3.0
    handle_stiffness_n_m: float = 300.0
    cue_force_n: float = 1.5
    cue_s: float = 0.2
    cue_hz: float = 30.0
    cue_every_s: float = 2.0
    cue_axis_device: tuple = (0.0, 0.0, 1.0)
    learn_from: tuple = ("teacher", "learner")
    request_after_s: float = 0.1
    learner_margin: float = 0.05

    def __post_init__(self):
        for name in ("teacher_confidence", "default_confidence"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ConfigError(f"ArbitrationConfig.{name} must be in [0, 1], got {v!r}")
        if not self.default_confidence < self.teacher_confidence:
            raise ConfigError("the default's confidence must be below the teacher's")
        for name in ("blend_s", "min_dwell_s", "push_deadband_n", "cue_force_n", "cue_s", "request_after_s",
                     "learner_margin"):
            check_number(getattr(self, name), f"ArbitrationConfig.{name}", strict=False)
        for name in ("handle_stiffness_n_m", "cue_hz", "cue_every_s"):
            check_number(getattr(self, name), f"ArbitrationConfig.{name}")
        if not (isinstance(self.takeover_bit, int) and 0 <= self.takeover_bit < 32):
            raise ConfigError(f"takeover_bit must be a bit number 0-31, got {self.takeover_bit!r}")
        axis = np.asarray(self.cue_axis_device, dtype=float)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
            raise ConfigError(f"cue_axis_device must be a non-zero 3-vector, got {self.cue_axis_device!r}")
        object.__setattr__(self, "cue_axis_device", tuple(float(v) for v in axis / np.linalg.norm(axis)))
        bad = [s for s in self.learn_from if s not in LEARN_FROM]
        if bad:
            raise ConfigError(f"learn_from takes {', '.join(LEARN_FROM)}; got {', '.join(map(str, bad))}")
        object.__setattr__(self, "learn_from", tuple(self.learn_from))


class Arbitrator:
    """The decision of one cycle (no motion): :meth:`decide` returns the source code."""

    def __init__(self, config: ArbitrationConfig, dt_s: float):
        self.config = config
        self._dwell = int(round(config.min_dwell_s / dt_s))
        self.reset()

    def reset(self, source: int = DEFAULT) -> None:
        self.source = source
        self._held = self._dwell  # a start may hand over at once
        self._settled = False

    def decide(self, teacher_present: bool, confidences, changed: bool = True) -> int:
        """``confidences``: each learner's latest (None: none yet, taken as 0).  ``changed``:
        False when ``confidences`` are the same as at the last call (the learners tick at their
        rate, the decision runs every cycle): when the last call, with the teacher absent,
        wanted the source that is in control and the teacher is still absent, the decision is
        that source again (it depends only on the confidences and the source), so only the
        dwell counts; the same decisions as with ``changed`` always True (tested)."""
        self._held += 1
        if not changed and self._settled and not teacher_present:
            return self.source
        c = self.config
        self._settled = False
        if teacher_present:
            want = TEACHER
        else:
            best, k_best = -1.0, -1
            for k, v in enumerate(confidences):
                v = 0.0 if v is None else v
                if k + 2 == self.source:
                    v += c.learner_margin  # the learner in control keeps it unless clearly beaten
                if v > best:
                    best, k_best = v, k
            if k_best >= 0 and k_best + 2 == self.source:
                best -= c.learner_margin
            want = 2 + k_best if k_best >= 0 and best >= c.default_confidence else DEFAULT
            self._settled = want == self.source
            if want != self.source and self.source != TEACHER and self._held < self._dwell:
                want = self.source  # a learner or the default keeps control for min_dwell_s
        if want != self.source:
            self.source, self._held = want, 0
        return self.source


def smoothstep(s: float) -> float:
    """``3 s^2 - 2 s^3`` on [0, 1] (0 below, 1 above)."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    return s * s * (3.0 - 2.0 * s)


@dataclass
class TeachStats:
    """Per trial: ``cycles`` in control per source name, ``hand_overs``, ``requests``
    (demonstrations requested), ``teacher_takeovers``."""

    cycles: dict = field(default_factory=dict)
    hand_overs: int = 0
    requests: int = 0
    teacher_takeovers: int = 0


class ArbitratedSource:
    """The loop's command source of a teaching session (module docstring).

    ``teleop``: the teacher's ``TeleopMapping`` (its ``config`` is this source's: the loop
    reads ``R_world_device`` and ``clutch_bit`` from it); ``learners``: ``PolicySource``s
    (their confidence hold off: the arbitration replaces it), all at one tick rate;
    ``names``: the learners' names; ``on_event(kind, **labels)``: where events go (a
    session's recorder).  Every source bounds its own velocity (the mapping and the
    ``PolicySource`` scale a step down as a whole to the teleop bound), and so does the ramp:
    a convex combination of two steps within a per-joint bound is within it.
    Call :meth:`observe` after every cycle with that cycle's signals.
    Attributes per cycle: ``source`` (code), ``blend`` (the incoming source's weight, 1 when
    no hand-over is running), ``confidences`` (each learner's latest, None before its first
    tick), ``requesting`` (the default holds and a demonstration is requested), ``stats``
    (:class:`TeachStats` of the trial), ``gave_up`` (always False: the teacher is there, so a
    trial runner's confidence give-up never ends a teaching trial).
    """

    gave_up = False

    def __init__(self, teleop, learners, config: ArbitrationConfig = ArbitrationConfig(), names=(),
                 on_event=None):
        self.teleop = teleop
        self.config = teleop.config
        self.arbitration = config
        self.learners = list(learners)
        self.names = tuple(names) or tuple(f"learner{k}" for k in range(len(self.learners)))
        if len(self.names) != len(self.learners):
            raise ConfigError("give one name per learner")
        self._dt = teleop.config.dt_s
        self._inv_dt = 1.0 / self._dt
        self.arbitrator = Arbitrator(config, self._dt)
        self._blend_cycles = max(1, int(round(config.blend_s / self._dt))) if config.blend_s > 0 else 0
        n = max(self._blend_cycles, 1)
        self._ramp = [smoothstep(k / n) for k in range(n + 1)]  # the ramp's weight at its k-th cycle
        self._on_event = on_event or (lambda kind, **labels: None)
        self._clutch = 1 << teleop.config.clutch_bit
        self._takeover = 1 << config.takeover_bit
        self._push_m2 = (config.push_deadband_n / config.handle_stiffness_n_m) ** 2
        self._request_cycles = int(round(config.request_after_s / self._dt))
        self._learning_listeners: list = []
        self.confidences: list = [None] * len(self.learners)
        self._x: list = [None] * len(self.learners)
        for k, src in enumerate(self.learners):
            src.add_tick_listener(self._tick_listener(k))
        self._cycle = 0
        self._cmds = [None] * len(self.learners)
        self.new_trial()
        self._q = None
        self._q_tick_measured = None
        self.reset(teleop.q_target)  # None before the loop's first hold_at: reset() then

    # -- hooks ---------------------------------------------------------------------------
    def add_learning_listener(self, fn) -> None:
        """``fn(x, y, source, q)`` at every learning tick (learner 0's ticks from its second):
        ``x`` the input of the tick before (learner 0's input vector), ``y`` (nq,) what was
        executed over that tick in the learners' output kind (a velocity: the tick mean of
        the command; a target: the command now), ``source`` the name of who was in control at
        that tick, ``q`` (nq,) the measured joints then.  Arrays are the listener's own."""
        self._learning_listeners.append(fn)

    def _tick_listener(self, k: int):
        def on_tick(source, info) -> None:
            self.confidences[k] = info.confidence
            self._fresh = True  # the next decision reads them
            if k == 0:
                self._learning_tick(info)
            self._x[k] = info.x

        return on_tick

    def record_filler(self, views: dict):
        """For ``Loop.add_record_filler``: ``views`` the cycle record's writable fields (the
        layout of :func:`record_fields` for this source's names); the returned ``fill()``
        writes, every cycle, who is in control, the ramp's weight and each learner's latest
        confidence (NaN before its first tick): three 0-d writes and one per learner."""
        try:
            control, blend = views[CONTROL_FIELD], views[BLEND_FIELD]
            conf = [views[confidence_field(n)] for n in self.names]
        except KeyError as err:
            raise ConfigError(f"the cycle record has no field {err.args[0]!r}: build the session with "
                              "forcelfd.arbitration.record_fields(names)") from err
        nan = math.nan
        pairs = list(enumerate(conf))

        def fill() -> None:
            control[...] = self.source
            blend[...] = self.blend
            c = self.confidences
            for k, view in pairs:
                v = c[k]
                view[...] = nan if v is None else v

        return fill

    # -- the loop's interface ------------------------------------------------------------
    def reset(self, q) -> None:
        """Hold at ``q`` (nq,) rad with the default in control (a trial's start, a fault).  A
        reset that takes the arm from another source within a trial (the loop's reset at a
        supervisor fault) is a ``control`` event with ``reason`` "reset" (not a hand-over: no
        ramp), so that the events say who was in control every cycle as the records do.  When
        the default already held, its hold goes on: the time it has held and its demonstration
        request are kept, so the supervisor's holds (the loop resets its source on every
        cycle it is not active, e.g. a stale sample) do not keep the teacher from being asked.
        :meth:`new_trial` starts them afresh."""
        prev = getattr(self, "source", None)
        held = prev == DEFAULT
        if prev is not None and not held and any(self._counts):
            self._on_event("control", cycle=self._cycle, source=source_name(DEFAULT, self.names),
                           previous=source_name(prev, self.names), reason="reset",
                           confidences=self._rounded_confidences())
            self._resume_to = prev  # the arm back to it right after the fault: a resume, not a hand-over
            self._resume_cycle = self._cycle
        if q is not None:
            self._q = np.array(q, dtype=float)
            self._zero = np.zeros_like(self._q)
            self._prev = [self._q] * (2 + len(self.learners))  # per source: its target last cycle
            self._hold_cmd = SourceCommand(self._q.copy(), self._zero, False)
            self.teleop.reset(self._q)
            for src in self.learners:
                src.reset(self._q)
        self.arbitrator.reset(DEFAULT)
        self.source = DEFAULT
        self._from = DEFAULT
        self._k_blend = self._blend_cycles  # no hand-over running
        self.blend = 1.0
        self._q_tick = None
        self._tick_source = DEFAULT
        self._p_rest = None
        self._offset = None
        if not held:
            self._forget_request()

    def _forget_request(self) -> None:
        self.requesting = False
        self._cue_start = None
        self._default_cycles = 0

    def new_trial(self) -> None:
        """Forget the learners' trial state (each ``PolicySource.new_trial``), the trial's
        statistics and the default's hold."""
        self._forget_request()
        for src in self.learners:
            src.new_trial()
        self._counts = [0] * (2 + len(self.learners))
        self._hand_overs = self._requests = self._takeovers = 0
        self._resume_to, self._resume_cycle = None, 0
        self.confidences = [None] * len(self.learners)
        self._fresh = True
        self._x = [None] * len(self.learners)

    def observe(self, wrench_ext, q) -> None:
        for src in self.learners:
            src.observe(wrench_ext, q)

    @property
    def q_target(self) -> np.ndarray:
        return self._q

    def teacher_present(self, handle) -> bool:
        """The takeover button is held or the hand pushes past the deadband (the handle's
        displacement from where it rested when last free)."""
        if handle.buttons & self._takeover:
            return True
        x, y, z = handle.p_device_handle.tolist()
        if self._p_rest is None:
            self._p_rest = (x, y, z)
            return False
        x0, y0, z0 = self._p_rest
        return (x - x0) ** 2 + (y - y0) ** 2 + (z - z0) ** 2 > self._push_m2

    def step(self, handle, q):
        """This cycle's command (a ``SourceCommand``, or the source's own command object when
        one source is in control with no ramp running: ``q_target``, ``dq_cmd``)."""
        self._cycle += 1
        present = self.teacher_present(handle)
        cmds = self._cmds
        for k, src in enumerate(self.learners):
            cmds[k] = src.step(handle, q)
        prev = self.source
        new = self.arbitrator.decide(present, self.confidences, self._fresh)
        self._fresh = False
        if new != prev:
            self._hand_over(prev, new)
        src = self.source
        blending = self._k_blend < self._blend_cycles
        tc = None
        if src == TEACHER or (blending and self._from == TEACHER):
            h = handle
            if present and not handle.buttons & self._clutch:  # a push engages the mapping too
                h = HandleCommand(handle.t_ns, handle.p_device_handle, handle.R_device_handle,
                                  handle.buttons | self._clutch)
            tc = self.teleop.step(h, q)
        if blending:
            out = self._blended(cmds, tc)
        elif src >= 2:
            out = cmds[src - 2]
        elif src == TEACHER:
            out = tc if self._offset is None else SourceCommand(tc.q_target + self._offset, tc.dq_cmd, True)
        else:
            out = self._hold_cmd
        self._q = out.q_target
        targets = self._prev  # each source's target of this cycle: the next ramp's steps are differences
        for k, c in enumerate(cmds):
            targets[2 + k] = c.q_target
        if tc is not None:
            targets[TEACHER] = tc.q_target
        self._request(handle.t_ns)
        self._counts[src] += 1
        return out

    def _blended(self, cmds, tc) -> SourceCommand:
        """One cycle of the ramp: the two sources' steps blended."""
        k = self._k_blend = self._k_blend + 1
        w = self.blend = self._ramp[k]
        # each source's step is within its velocity bound, so is their convex combination
        if self._from == DEFAULT:  # the default's step is zero: one product (the common ramps)
            step = self._source_step(self.source, cmds, tc)
            step *= w
        elif self.source == DEFAULT:
            step = self._source_step(self._from, cmds, tc)
            step *= 1.0 - w
        else:
            step = (1.0 - w) * self._source_step(self._from, cmds, tc) + w * self._source_step(self.source, cmds, tc)
        q = self._q + step
        if k == self._blend_cycles:  # the ramp ends: the incoming source from here on
            self.blend = 1.0
            if self.source >= 2:
                self.learners[self.source - 2].sync(q)  # a target learner's targets are absolute
            elif self.source == TEACHER:
                self._offset = q - tc.q_target  # kept while the teacher holds, as a re-index would
            else:
                self._hold_cmd = SourceCommand(q.copy(), self._zero, False)
        step *= self._inv_dt
        return SourceCommand(q, step, self.source == TEACHER)

    def _source_step(self, code: int, cmds, tc) -> np.ndarray:
        """A new array: the source's step of this cycle (the default's: zeros)."""
        if code == DEFAULT:
            return np.zeros_like(self._zero)
        now = tc.q_target if code == TEACHER else cmds[code - 2].q_target
        return now - self._prev[code]

    @property
    def stats(self) -> TeachStats:
        """The trial's :class:`TeachStats` (cycles per source, hand-overs, requests)."""
        names = SOURCE_NAMES + self.names
        return TeachStats(dict(zip(names, map(int, self._counts))), self._hand_overs, self._requests,
                          self._takeovers)

    # -- internals -----------------------------------------------------------------------
    def _rounded_confidences(self) -> list:
        """Each learner's latest confidence to 4 places (None: none yet), as events record it."""
        return [None if c is None else round(float(c), 4) for c in self.confidences]

    def _hand_over(self, prev: int, new: int) -> None:
        q = self._q
        self._offset = None
        if prev == TEACHER:
            self._p_rest = None  # the spring's rest: where the hand leaves the handle
        if new == TEACHER:
            self.teleop.reset(q)
            self._prev[TEACHER] = q
        elif new >= 2:
            self.learners[new - 2].reset(q)
            self._prev[new] = q
        self._hold_cmd = SourceCommand(q.copy(), self._zero, False)
        self._from, self.source = prev, new
        resumed = prev == DEFAULT and new == self._resume_to and self._cycle <= self._resume_cycle + 1
        self._resume_to = None
        if not resumed:  # a fault's reset and the resume after it are not the arbitration's hand-overs
            self._hand_overs += 1
            self._takeovers += new == TEACHER
        self._k_blend = 0 if self._blend_cycles else self._blend_cycles
        self._on_event("control", cycle=self._cycle, source=source_name(new, self.names),
                       previous=source_name(prev, self.names),
                       confidences=self._rounded_confidences(),
                       **({"reason": "resume"} if resumed else {}))

    def _request(self, t_ns: int) -> None:
        """The default holds: a demonstration is requested (an event when it starts)."""
        if self.source != DEFAULT and not (self._default_cycles or self.requesting or self._cue_start is not None):
            return  # another source acts and no request is running: nothing to change
        self._default_cycles = self._default_cycles + 1 if self.source == DEFAULT else 0
        requesting = self._default_cycles > self._request_cycles
        if requesting and not self.requesting:
            self._cue_start = t_ns
            self._requests += 1
            self._on_event("demo_request", cycle=self._cycle,
                           confidences=self._rounded_confidences())
        elif not requesting:
            self._cue_start = None
        self.requesting = requesting

    def cue_phase_s(self, t_ns: int) -> float | None:
        """Seconds into the current cue pulse, or None when no pulse is due now."""
        if self._cue_start is None:
            return None
        c = self.arbitration
        s = ((t_ns - self._cue_start) * 1e-9) % c.cue_every_s
        return s if s < c.cue_s else None

    def _learning_tick(self, info) -> None:
        q_now = self._q
        if self._q_tick is not None and self._x[0] is not None and self._learning_listeners:
            if self.learners[0].controller.output == "velocity":  # the tick mean of the command
                y = (q_now - self._q_tick) * self.learners[0].controller.rate_hz
            else:  # the next target: the command one tick on
                y = q_now.copy()
            who = source_name(self._tick_source, self.names)
            who_kind = who if self._tick_source < 2 else "learner"
            if who_kind in self.arbitration.learn_from:
                for fn in self._learning_listeners:
                    fn(self._x[0].copy(), y, who, self._q_tick_measured.copy())
        self._q_tick = q_now.copy()
        self._q_tick_measured = np.array(info.q, dtype=float)
        self._tick_source = self.source


class CueRenderer:
    """A ``forcelfd.rendering.ForceRenderer`` with the demonstration request's cue added.

    ``inner``: the session's renderer (its clamp: ``inner.config.max_force_n``); ``source``: the
    :class:`ArbitratedSource` (``cue_phase_s``); ``t_ns()``: the loop's time; ``ok()``: the
    supervisor allows force (no cue during a fault).  The cue is a sine of ``cue_force_n``
    along ``cue_axis_device`` at ``cue_hz``, on top of what the inner renderer gives, the sum's
    force clamped to the inner's ``max_force_n`` and its change per cycle to the inner's rate
    limit (the sine's own peak rate is ``2 pi cue_hz cue_force_n``), also as a pulse ends.
    While the supervisor is not OK (``ok()`` false) the output is the inner's (zero) at once.
    """

    def __init__(self, inner, source: ArbitratedSource, t_ns, ok=lambda: True):
        self.inner, self.source, self._t_ns, self._ok = inner, source, t_ns, ok
        self.config = inner.config
        c = source.arbitration
        self._amp = min(c.cue_force_n, self.config.max_force_n)
        self._axis_l = tuple(c.cue_axis_device)
        self._max = self.config.max_force_n
        self._w = 2.0 * math.pi * c.cue_hz
        self._step = self.config.max_force_rate_n_s * self.config.dt_s
        self._last = np.zeros(6)
        self._last_f = None  # the last output's force while a pulse or its decay runs

    @property
    def clamped(self) -> bool:
        return self.inner.clamped

    @property
    def output(self) -> np.ndarray:
        return self._last.copy()

    def reset(self) -> None:
        self.inner.reset()
        self._last = np.zeros(6)
        self._last_f = None  # the last output's force while a pulse or its decay runs

    def render(self, wrench_ext_sensor, R_device_sensor, active: bool) -> np.ndarray:
        out = self.inner.render(wrench_ext_sensor, R_device_sensor, active)
        if self._last_f is None and not self.source.requesting:  # the common case: no cue
            self._last = out
            return out
        s = self.source.cue_phase_s(self._t_ns())
        ok = self._ok()
        cue = s is not None and ok
        if not ok or (not cue and self._last_f is None):  # a fault: zero at once, as the inner's
            self._last, self._last_f = out, None
            return out
        # on Python floats, as the inner renderer works: 3-vectors are cheaper so than in numpy
        f0, f1, f2 = out[:3].tolist()
        if cue:
            a = self._amp * math.sin(self._w * s)
            ax, ay, az = self._axis_l
            f0, f1, f2 = f0 + a * ax, f1 + a * ay, f2 + a * az
            n = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
            if n > self._max:
                k = self._max / n
                f0, f1, f2 = f0 * k, f1 * k, f2 * k
        l0, l1, l2 = self._last_f or self._last[:3].tolist()
        d0, d1, d2 = f0 - l0, f1 - l1, f2 - l2
        dn = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if dn > self._step:  # also after a pulse: back to the inner's output at the rate limit
            k = self._step / dn
            f0, f1, f2 = l0 + d0 * k, l1 + d1 * k, l2 + d2 * k
        out[0], out[1], out[2] = f0, f1, f2
        settled = not cue and dn <= self._step
        self._last_f = None if settled else (f0, f1, f2)
        self._last = out
        return out


__all__ = ["ArbitratedSource", "ArbitrationConfig", "Arbitrator", "BLEND_FIELD", "CONTROL_FIELD", "CueRenderer",
           "DEFAULT", "TEACHER", "confidence_field", "record_fields", "smoothstep", "source_name"]
