"""The task contract: what a task plug-in gives the application layer.

A task is a :class:`Task` object registered by name (:data:`forcelfd.registry.TASKS`, entry
point group ``forcelfd.tasks``).  It says what learning needs to know (the action kind and the
wrench frame), what teaching needs (a runner: the world, the scripted teacher, the start
schedule, the end of a demonstration, the metadata) and what reproduction needs (the
workspace, the trial rules, the baselines).  The core never names a task: it asks the
registry.  forcelfd's own are ``forcelfd.tasks.ball_in_box_task`` and
``forcelfd.tasks.pouring_task``; a new task is one package with one entry point.

A **runner** (:meth:`Task.runner`) is what :class:`forcelfd.app.teach.TeachSession` drives:

- ``world``: the simulated world (``forcelfd.tasks.world.World`` or anything with its
  ``step()``, ``sample``, ``time_ns``, ``timestep_ns``, ``reset``, ``model``/``data``);
- ``task``: the task's scene object (ball-in-box: its builder; pouring: the task);
- ``schedule(n) -> [labels]``: the demonstrations' labels, in order (each has ``task``);
- ``start(labels)``: reset the scene for that demonstration (may add labels);
- ``teacher_step() -> HandleCommand``: the scripted teacher's handle this period;
- ``check(max_s, tail_s) -> dict | None``: None while the demonstration goes on, else its end
  labels (``success``, ``duration_s``, ...);
- ``metadata() -> dict``: the session's ``task`` block (``name``, ``action``, ...);
- ``empty()``: the container without its contents (the payload is identified empty);
- ``random_demos`` / ``starts``: set by the application from ``TeachConfig`` when the task has
  positional starts (:attr:`Task.positional_starts`).

A **trial runner** (:meth:`Task.trials`) wraps a runner for replay: a :class:`TrialRunner`
subclass with the task's end rules and stall scene.
"""

from __future__ import annotations

import abc
from dataclasses import asdict

import numpy as np

from .errors import ConfigError
from .interfaces import HandleCommand

ACTIONS = ("dq_cmd", "q_cmd")  # joint velocity (integrated at 1 kHz) or next joint target
WRENCH_FRAMES = ("base", "sensor")
STALL_Q_RAD = 0.02
STALL_S = 5.0  # the replay's stall window (s): ReplayConfig.stall_s and `forcelfd replay --stall-s`


class Task(abc.ABC):
    """One task.  Class attributes (override them):

    ``name``: the registry name.  ``action``: what learning takes as the action, "dq_cmd"
    (joint velocity, the tick mean of the commanded velocity) or "q_cmd" (the next joint
    target).  ``wrench_frame``: the learning frame of the wrench inputs by default, "base"
    or "sensor".  ``workspace_rad``: in replay every joint stays this close to its start.
    ``default_demos``: the demonstrations of the paper's training set.  ``start_label``: the
    label that says where a trial starts; ``start_option``: the ``forcelfd replay`` option
    that gives the starts ("positions": 1-10 / random; "fill_ml": fill levels in ml).
    ``positional_starts``: the task takes random and given (x, y) starts
    (``TeachConfig.random_demos`` / ``starts``).  ``pushable``: replay can push the
    container (``ReplayConfig.push_world_n``).  ``baselines``: controller kinds besides the
    policy and the teacher that :meth:`baseline` builds.  ``demo_ends_at_success``: the task
    is done at its success, so what a session recorded after it is not the skill and training
    ends each successful demonstration there (``DatasetConfig.end_at_success``'s default).
    """

    name: str = ""
    action: str = "dq_cmd"
    wrench_frame: str = "base"
    workspace_rad: float = 0.5
    default_demos: int = 10
    start_label: str = "initial_position"
    start_option: str = ""
    positional_starts: bool = False
    pushable: bool = False
    baselines: tuple = ()
    demo_ends_at_success: bool = False

    @abc.abstractmethod
    def default_teleop(self):
        """The ``forcelfd.teleop.TeleopConfig`` the task wants."""

    @abc.abstractmethod
    def runner(self, teleop, seed: int):
        """A runner (module docstring) for the mapping ``teleop``, seeded with ``seed``."""

    @abc.abstractmethod
    def trials(self, inner, source, labels: list, stall_s: float) -> "TrialRunner":
        """``inner`` (a runner) wrapped for replay trials with ``labels`` (a TrialRunner)."""

    def trial_labels(self, start, seed: int) -> dict:
        """A replay trial's first labels after ``task``: its start and seeds, in order."""
        return {self.start_label: start, "teacher_seed": int(seed)}

    def start_tag(self, start) -> str:
        """A trial's start as a file-name tag."""
        return str(start)

    def check_start(self, runner, start) -> None:
        """Raise ConfigError when ``start`` (a given positional start) is impossible."""

    def intervention(self, runner):
        """The scripted teacher's rules for taking the handle from a learner in a teaching
        session (``forcelfd teach``): an object with ``reset()`` (a new trial) and
        ``wants(t_ns, requested_ns, holding) -> bool`` (world time; when the standing
        demonstration request began, or None; whether the hand holds the handle now): whether
        the hand holds it this period.  ``runner``: this task's runner (its ``teacher``).
        None (the default): the application's generic rule, which only answers requests
        (``forcelfd.app.interactive``)."""
        return None

    def expert(self, runner, arm, teleop):
        """DAgger's labeller (``forcelfd teach --dagger``): the scripted teacher as an expert
        that watches a learner act and says what it would do.  An object with ``reset()`` (a
        new trial), ``follow()`` (every period while the learner acts: the teacher's own state
        from what it sees, so that it decides from where the learner has the task) and
        ``label(q, dt_s) -> (nq,)``: the teacher's action from the arm at ``q`` (rad) over the
        next ``dt_s`` s, in the task's action kind (a joint velocity, rad/s, for ``dq_cmd``), as
        its hand would produce it through the teleop mapping.  ``runner``: this task's runner
        (its ``teacher``); ``arm``: the ``forcelfd.robot.ArmModel``; ``teleop``: the session's
        ``TeleopConfig``.  None (the default): the task has no expert."""
        return None

    def baseline(self, kind: str, session, rate_hz: float):
        """The baseline controller ``kind`` (one of :attr:`baselines`) for a replay session."""
        raise ConfigError(f"the {kind} controller is not a baseline of {self.name}")


class TrialRunner:
    """A task's runner with replay's trials: our trials' order and, when a controller acts,
    a resting handle instead of the teacher.  A trial also ends when the controller gave up
    (held ``give_up_s``) or stalled; its end labels gain ``outcome``, ``time_s`` and the hold
    statistics.  Task specifics in subclasses: :meth:`task_check`, :meth:`give_up`,
    :meth:`end_labels`, :meth:`scene` and ``STALL_SCENE`` (the scene's stall threshold).

    ``source``: the controller's command source (``forcelfd.control.PolicySource``, with
    ``q_target``, ``new_trial()``, ``gave_up`` and ``stats``) or None for the teacher.
    """

    STALL_CHECK_NS = 100_000_000  # look for a stall every 100 ms of world time
    STALL_SCENE = 0.0

    def __init__(self, inner, source, labels: list[dict], stall_s: float = 0.0):
        self.inner, self.source, self.labels = inner, source, labels
        self.world = inner.world
        self.stall_s = stall_s
        self._snaps: list = []
        self._still = HandleCommand(0, np.zeros(3), np.eye(3), 0)  # nobody holds the handle

    def __getattr__(self, name):  # task, teacher, ...: the inner runner's
        return getattr(self.inner, name)

    def schedule(self, n_demos: int) -> list[dict]:
        return self.labels[:n_demos]

    def start(self, labels: dict) -> None:
        self.inner.start(labels)
        self._snaps = []
        if self.source is not None:
            self.source.new_trial()

    def teacher_step(self):
        return self.inner.teacher_step() if self.source is None else self._still

    def check(self, max_s: float, tail_s: float) -> dict | None:
        end = self.task_check(max_s, tail_s)
        why = None
        if end is None and self.source is not None:
            why = "held" if self.source.gave_up else ("stalled" if self._stalled() else None)
            if why:
                end = self.give_up()
        if end is None:
            return None
        ok = bool(end["success"])
        end = end | {"outcome": "success" if ok else (why or end.pop("why", "timeout")),
                     "time_s": end["duration_s"] if ok else None} | self.end_labels()
        return end | (asdict(self.source.stats) if self.source is not None else {})

    def metadata(self) -> dict:
        return self.inner.metadata()

    def _stalled(self) -> bool:
        """Neither the command (``STALL_Q_RAD``) nor the scene (``STALL_SCENE``) moved over
        the last ``stall_s``."""
        t = self.world.time_ns
        if self.stall_s <= 0 or t % self.STALL_CHECK_NS:
            return False
        scene = self.scene()
        snap = np.concatenate([self.source.q_target, scene])
        self._snaps.append((t, snap))
        while self._snaps and self._snaps[0][0] < t - self.stall_s * 1e9 - 1:
            self._snaps.pop(0)
        if self._snaps[0][0] > t - self.stall_s * 1e9 + 1:
            return False
        dev = np.abs(np.array([v for _, v in self._snaps]) - snap).max(axis=0)
        return bool(dev[:-len(scene)].max() < STALL_Q_RAD and dev[-len(scene):].max() < self.STALL_SCENE)

    # -- task specifics (subclasses) ---------------------------------------------------
    def task_check(self, max_s: float, tail_s: float) -> dict | None:
        return self.inner.check(max_s, tail_s)

    def give_up(self) -> dict:
        return {"success": False, "duration_s": round(self.world.time_ns * 1e-9, 4)}

    def end_labels(self) -> dict:
        return {}

    def scene(self) -> np.ndarray:
        raise NotImplementedError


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


def jsonable(d: dict) -> dict:
    """``d`` with its tuple values as lists (session metadata is JSON)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
