"""Clocks for the fixed-rate loop: a wall clock and a simulated clock.

Both put cycle ``k`` on the grid ``t0 + k * period_ns`` and give the loop one :class:`Tick`
per cycle from :meth:`Clock.wait`.  The loop takes every time it records from its clock's
``now_ns()``, so under the simulated clock a session is a pure function of its seed.

Overruns (as ros2_control's controller manager does): when a cycle's work ends after the
next deadline, that deadline is missed; the schedule skips ahead by the whole number of
periods needed to land in the future and waits for that grid point.  It never runs a burst
of short cycles to catch up.  ``Tick.skipped`` says how many deadlines were skipped just
before this cycle, so the cycle numbers of the ticks have gaps exactly there.

Task listeners (:meth:`Clock.add_task_listener`) are told what the clock did between two
cycles: each stepper's and slack task's run and the whole wait, with host times
(``time.monotonic_ns``, also under the simulated clock).  With none registered a wait pays
one test of an empty list.
"""

from __future__ import annotations

import abc
import gc
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .errors import ConfigError

PERIOD_1KHZ_NS = 1_000_000


@dataclass(frozen=True, slots=True)
class Tick:
    """One cycle start: ``cycle`` (grid index), ``deadline_ns``, ``start_ns`` (when the cycle
    actually started, same clock), ``skipped`` (deadlines skipped just before it)."""

    cycle: int
    deadline_ns: int
    start_ns: int
    skipped: int = 0

    @property
    def lateness_ns(self) -> int:
        return self.start_ns - self.deadline_ns


class Clock(abc.ABC):
    """The loop's time source and pacer.  ``overruns``: cycles that ran past the next
    deadline; ``skipped``: deadlines skipped in total."""

    def __init__(self, period_ns: int):
        if not (isinstance(period_ns, int) and period_ns > 0):
            raise ConfigError(f"clock period must be a positive integer of ns, got {period_ns!r}")
        self.period_ns = period_ns
        self.overruns = 0
        self.skipped = 0
        self.notes: list[str] = []  # one-line messages for the user (e.g. no SCHED_FIFO)
        self._cycle = -1
        self._deadline = 0
        self._steppers: list[Callable[[int], None]] = []
        self._task_listeners: list[Callable[[str, int, int, int], object]] = []

    def add_stepper(self, step: Callable[[int], None]) -> None:
        """``step(t_ns)`` advances a simulated world by one period to ``t_ns``; it runs on every
        :meth:`wait` after the first, before the new cycle (steppers run in the order added)."""
        self._steppers.append(step)

    def add_task_listener(self, fn: Callable[[str, int, int, int], object]) -> None:
        """``fn(kind, index, t_start_ns, t_end_ns)`` after the clock ran something for the loop
        (host ``time.monotonic_ns`` times): ``"stepper"`` (``index``: the stepper's place in
        the order added), ``"slack"`` (a slack task, :meth:`WallClock.add_slack_task`) and
        ``"wait"`` (``index``: the new cycle; from the call of :meth:`wait` to the tick's
        start).  It runs on the loop's thread, in the slack: no I/O, no waiting."""
        self._task_listeners.append(fn)

    def _tell(self, kind: str, index: int, t_start_ns: int, t_end_ns: int) -> None:
        for fn in self._task_listeners:
            fn(kind, index, t_start_ns, t_end_ns)

    def _advance(self, t_ns: int) -> None:
        if self._task_listeners:
            for i, step in enumerate(self._steppers):
                t0 = time.monotonic_ns()
                step(t_ns)
                self._tell("stepper", i, t0, time.monotonic_ns())
            return
        for step in self._steppers:
            step(t_ns)

    @abc.abstractmethod
    def now_ns(self) -> int: ...

    @abc.abstractmethod
    def wait(self) -> Tick:
        """Block until the next cycle's deadline (or advance to it) and return its Tick."""

    def start(self) -> None:
        """Called once before the first :meth:`wait`."""

    def stop(self) -> None:
        """Called once after the loop ends (restores what :meth:`start` changed)."""

    def _next(self, now: int) -> tuple[int, int, int]:
        """(cycle, deadline, skipped) of the next grid point that is not already past."""
        if self._cycle < 0:
            return 0, now, 0
        deadline = self._deadline + self.period_ns
        skipped = 0
        if now > deadline:  # overrun: skip whole periods, never burst
            skipped = math.ceil((now - deadline) / self.period_ns)
            deadline += skipped * self.period_ns
            self.overruns += 1
            self.skipped += skipped
        return self._cycle + 1 + skipped, deadline, skipped


class SimClock(Clock):
    """Simulated time: exactly one period per cycle, no sleeping, no overruns.

    ``step(t_ns)`` (optional; more with :meth:`add_stepper`) is called on every :meth:`wait`
    after the first with the new time, to advance the world by one period.  ``now_ns()``
    does not move within a cycle, so recorded stage times are zero and a session is a pure
    function of its seed.
    """

    def __init__(self, period_ns: int = PERIOD_1KHZ_NS, step: Callable[[int], None] | None = None, t0_ns: int = 0):
        super().__init__(period_ns)
        self._t = int(t0_ns)
        if step is not None:
            self.add_stepper(step)

    def now_ns(self) -> int:
        return self._t

    def wait(self) -> Tick:
        t_enter = time.monotonic_ns() if self._task_listeners else 0
        if self._cycle >= 0:
            self._t += self.period_ns
            self._advance(self._t)
        self._cycle += 1
        self._deadline = self._t
        if self._task_listeners:
            self._tell("wait", self._cycle, t_enter, time.monotonic_ns())
        return Tick(self._cycle, self._t, self._t, 0)


class WallClock(Clock):
    """The host's monotonic clock: sleep until ``spin_ns`` before each deadline, then spin.

    Steppers (a simulated world under the wall clock) run at the start of :meth:`wait`, in
    the slack after a cycle's work; their time counts towards an overrun, not towards the
    cycle's stage times.

    ``realtime``: ask for SCHED_FIFO priority ``priority`` for the loop thread; ``cpu``: pin
    it to that CPU.  When the OS refuses, the loop runs anyway and :attr:`notes` holds one
    line saying why and what to do.  ``switch_interval_s``: while running, the interpreter's
    thread switch interval (``sys.setswitchinterval``) is lowered to this so the session
    writer thread can never hold the GIL for more than that when a deadline comes (Python's
    default is 5 ms: five whole periods); None leaves it alone.

    Slack tasks (:meth:`add_slack_task`; the pipelined loop's bus collection) run after the
    steppers and the collector: ``task(until_ns)`` may wait (in ``select``, say) but returns
    by ``until_ns = deadline - slack_margin_ns`` (default 60 us: a frame taken just before it
    is handled by the deadline); they too count towards an overrun only, and a wait that
    reaches ``until_ns`` before them does not call them.

    ``gc_in_slack``: while running, the garbage collector does not start on its own (it would
    start inside a cycle whenever an allocation crosses its threshold, and a full collection
    of this process's heap takes about 20 ms); what exists at :meth:`start` is frozen out of
    it (``gc.freeze``), and the young generations are collected in the slack, before the
    sleep, when at least ``gc_margin_ns`` are left (always once ``gc_force_factor`` times the
    threshold of allocations is pending, so cyclic garbage never piles up).  :meth:`stop`
    restores the collector.
    """

    def __init__(self, period_ns: int = PERIOD_1KHZ_NS, *, spin_ns: int = 200_000, realtime: bool = False,
                 priority: int = 80, cpu: int | None = None, switch_interval_s: float | None = 2e-4,
                 gc_in_slack: bool = True, gc_margin_ns: int = 150_000, gc_force_factor: int = 20,
                 slack_margin_ns: int | None = None):
        super().__init__(period_ns)
        if not (isinstance(spin_ns, int) and 0 <= spin_ns <= period_ns):
            raise ConfigError(f"spin_ns must be an integer in [0, period_ns], got {spin_ns!r}")
        if slack_margin_ns is None:
            slack_margin_ns = min(period_ns, 60_000)
        if not (isinstance(slack_margin_ns, int) and 0 <= slack_margin_ns <= period_ns):
            raise ConfigError(f"slack_margin_ns must be an integer in [0, period_ns], got {slack_margin_ns!r}")
        self.slack_margin_ns = slack_margin_ns
        # SCHED_FIFO granted and no real-time bandwidth limit (set by start()): a slack task may
        # poll instead of sleeping (a busy CPU stays fast: on a virtual machine, an idle one is
        # slow to come back)
        self.busy_wait_ok = False
        self._slack_tasks: list[Callable[[int], object]] = []
        if switch_interval_s is not None and not (0 < switch_interval_s <= 0.1):
            raise ConfigError(f"switch_interval_s must be in (0, 0.1] s, got {switch_interval_s!r}")
        self.spin_ns = spin_ns
        self.realtime = realtime
        self.priority = priority
        self.cpu = cpu
        self.switch_interval_s = switch_interval_s
        self._saved_switch: float | None = None
        self._saved_sched: tuple | None = None
        self._saved_affinity: set | None = None
        self.gc_in_slack = gc_in_slack
        self.gc_margin_ns = gc_margin_ns
        self.gc_force_factor = gc_force_factor
        self.gc_collections = 0  # collections run in the slack
        self._gc_was_enabled: bool | None = None
        self._gc_threshold = gc.get_threshold()

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def add_slack_task(self, task: Callable[[int], object]) -> None:
        """``task(until_ns)`` runs on every :meth:`wait` after the first, in the slack before
        the deadline (class docstring), and must return by ``until_ns``."""
        self._slack_tasks.append(task)

    def take_tasks(self, other: "WallClock") -> None:
        """Run ``other``'s steppers and slack tasks here too, after this clock's own and in
        their order, and tell its task listeners: a session's clock replaced by another before
        the loop starts (the bench's sleep-only alternative)."""
        for step in other._steppers:
            self.add_stepper(step)
        for task in other._slack_tasks:
            self.add_slack_task(task)
        for fn in other._task_listeners:
            self.add_task_listener(fn)

    def wait(self) -> Tick:
        t_enter = time.monotonic_ns() if self._task_listeners else 0
        if self._steppers and self._cycle >= 0:
            self._advance(self._deadline + self.period_ns)  # a simulated world steps in the slack
        cycle, deadline, skipped = self._next(time.monotonic_ns())
        if self._gc_was_enabled is not None:
            self._collect_garbage(deadline)
        if self._slack_tasks and self._cycle >= 0:
            until = deadline - self.slack_margin_ns
            listened = bool(self._task_listeners)
            for i, task in enumerate(self._slack_tasks):
                t0 = time.monotonic_ns()
                if t0 >= until:
                    break
                task(until)
                if listened:
                    self._tell("slack", i, t0, time.monotonic_ns())
        remain = deadline - time.monotonic_ns()
        if remain > self.spin_ns:
            time.sleep((remain - self.spin_ns) / 1e9)
        now = time.monotonic_ns()
        while now < deadline:  # the last stretch: time.sleep wakes ~60 us late
            now = time.monotonic_ns()
        self._cycle, self._deadline = cycle, deadline
        if self._task_listeners:
            self._tell("wait", cycle, t_enter, now)
        return Tick(cycle, deadline, now, skipped)

    def _collect_garbage(self, deadline: int) -> None:
        """The collector's own schedule (thresholds of ``gc.get_threshold()``), run here."""
        young, mid, old = gc.get_count()
        t0, t1, t2 = self._gc_threshold
        if young < t0:
            return
        if young < self.gc_force_factor * t0 and deadline - time.monotonic_ns() < self.gc_margin_ns:
            return
        gc.collect(2 if mid >= t1 and old >= t2 else 1 if mid >= t1 else 0)
        self.gc_collections += 1

    def start(self) -> None:
        if self.gc_in_slack and self._gc_was_enabled is None:
            self._gc_was_enabled = gc.isenabled()
            gc.collect()
            gc.freeze()
            gc.disable()
        if self.switch_interval_s is not None:
            self._saved_switch = sys.getswitchinterval()
            sys.setswitchinterval(self.switch_interval_s)
        if self.cpu is not None:
            self._pin_cpu()
        if self.realtime:
            self._set_fifo()

    def stop(self) -> None:
        self.busy_wait_ok = False
        if self._gc_was_enabled is not None:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
            self._gc_was_enabled = None
        if self._saved_switch is not None:
            sys.setswitchinterval(self._saved_switch)
            self._saved_switch = None
        if self._saved_sched is not None:
            try:
                os.sched_setscheduler(0, self._saved_sched[0], os.sched_param(self._saved_sched[1]))
            except OSError:
                pass
            self._saved_sched = None
        if self._saved_affinity is not None:
            try:
                os.sched_setaffinity(0, self._saved_affinity)
            except OSError:
                pass
            self._saved_affinity = None

    def _pin_cpu(self) -> None:
        if not hasattr(os, "sched_setaffinity"):
            self.notes.append(f"CPU pinning is not available on this OS; the loop runs on any CPU")
            return
        try:
            self._saved_affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {self.cpu})
        except (OSError, ValueError) as err:
            self._saved_affinity = None
            self.notes.append(f"could not pin the loop to CPU {self.cpu} ({err}); choose one of "
                              f"{sorted(os.sched_getaffinity(0))}; the loop runs on any CPU")

    def _set_fifo(self) -> None:
        if not hasattr(os, "sched_setscheduler"):
            self.notes.append("SCHED_FIFO is not available on this OS; the loop runs at normal priority")
            return
        try:
            saved = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            self._saved_sched = saved
            limit = rt_limit()
            self.busy_wait_ok = limit is None
            if limit is not None:
                runtime, period = limit
                self.notes.append(
                    f"the kernel stops SCHED_FIFO threads for {(period - runtime) / 1000:g} ms of every "
                    f"{period / 1e6:g} s once they have run the rest (kernel.sched_rt_runtime_us={runtime}); "
                    "the loop sleeps in its slack to stay below that; 'sysctl -w kernel.sched_rt_runtime_us=-1' "
                    "(root) lifts the limit and lets it poll the slack")
        except PermissionError:
            self.notes.append(f"SCHED_FIFO priority {self.priority} was refused: run as root, give python "
                              "CAP_SYS_NICE, or raise 'rtprio' in /etc/security/limits.conf; "
                              "the loop runs at normal priority")
        except OSError as err:
            self.notes.append(f"SCHED_FIFO priority {self.priority} failed ({err}); the loop runs at normal priority")


def wall_reference() -> dict:
    """The epoch clock and the monotonic clock read together, ns: ``{"epoch_ns", "monotonic_ns"}``
    (the monotonic reading is the midpoint of two around the epoch one).  A wall-clock session
    records it, so its monotonic times map to dates: ``epoch = t_ns + epoch_ns - monotonic_ns``
    (``forcelfd.ros2``).  Simulated sessions do not: their time is the simulation's, and the same
    seed must give the same file."""
    m0 = time.monotonic_ns()
    epoch = time.time_ns()
    m1 = time.monotonic_ns()
    return {"epoch_ns": epoch, "monotonic_ns": (m0 + m1) // 2}


def rt_limit(root: str = "/proc/sys/kernel") -> tuple[int, int] | None:
    """The kernel's real-time bandwidth limit: (``sched_rt_runtime_us``, ``sched_rt_period_us``)
    when SCHED_FIFO / SCHED_RR threads may run only that much of each period (Linux default:
    950 ms of every 1 s; a thread that never sleeps is then stopped for 50 ms every second),
    None when unlimited (runtime -1) or not Linux."""
    try:
        runtime, period = (int(Path(root, name).read_text()) for name in ("sched_rt_runtime_us", "sched_rt_period_us"))
    except (OSError, ValueError):
        return None
    return None if runtime < 0 or runtime >= period else (runtime, period)


__all__ = ["PERIOD_1KHZ_NS", "Clock", "SimClock", "Tick", "WallClock", "rt_limit", "wall_reference"]
