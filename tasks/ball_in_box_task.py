"""Ball-in-box as a task plug-in (entry point ``ball-in-box`` of ``forcelfd.tasks``).

The paper's first task: a ball in a box held by the arm, taken out through a hole in one
wall by tilting the box (:mod:`.ball_in_box` builds the scene, :mod:`.teacher` holds the
scripted teacher, :mod:`.controllers` the baselines).  :data:`TASK` is the contract's object
(:class:`forcelfd.task.Task`); :class:`BallInBoxRunner` runs the demonstrations,
:class:`BallTrials` the replay trials.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from forcelfd.task import Task, TrialRunner, jsonable, training_schedule


class BallInBox(Task):
    """Ball-in-box: the action is the joint velocity (``dq_cmd``); learning reads the wrench
    in the robot's base axes by default, as the paper does (its {Tx, Ty, Fx} are base axes;
    ``forcelfd train --wrench-frame sensor`` is the option); replay keeps every joint within 0.5 rad of
    its start (the demonstrations stay within 0.2 rad); ten initial positions, four
    demonstrations each (the paper's set); random and given (x, y) starts; the container can
    be pushed; baselines ``hand-coded`` and ``random`` (:mod:`.controllers`).  The task is done
    when the ball is out: training ends each successful demonstration there, without the 0.2 s
    ``forcelfd teleop`` records after it (``demo_ends_at_success``; docs/learning.md)."""

    name = "ball-in-box"
    action = "dq_cmd"
    wrench_frame = "base"
    workspace_rad = 0.5
    default_demos = 40
    start_label = "initial_position"
    start_option = "positions"
    positional_starts = True
    pushable = True
    baselines = ("hand-coded", "random")
    demo_ends_at_success = True

    def default_teleop(self):
        from .ball_in_box import recommended_teleop

        return recommended_teleop()

    def runner(self, teleop, seed: int) -> "BallInBoxRunner":
        return BallInBoxRunner(teleop, seed)

    def trials(self, inner, source, labels: list, stall_s: float) -> "BallTrials":
        return BallTrials(inner, source, labels, stall_s)

    def check_start(self, runner, start) -> None:
        runner.task.set_start(start)  # off the floor: ConfigError

    def start_tag(self, start) -> str:
        return start if start == "random" else f"p{start}"

    def intervention(self, runner):
        from .interventions import BALL_CONFIG, BallIntervention

        return BallIntervention(runner.teacher, BALL_CONFIG)

    def expert(self, runner, arm, teleop):
        from .experts import BallExpert
        from .interventions import BALL_CONFIG, BallIntervention

        return BallExpert(runner.teacher, BallIntervention(runner.teacher, BALL_CONFIG), arm, teleop)

    def baseline(self, kind: str, session, rate_hz: float):
        from forcelfd.control import BaselineController

        from . import controllers as tc

        dt = 1.0 / rate_hz
        if kind == "hand-coded":
            ctrl = tc.HandCodedController(tc.HandCodedConfig.for_task(session.world, session.task), dt_s=dt)
        else:
            ctrl = tc.RandomController(tc.RandomConfig(seed=session.seed), dt_s=dt)
        return BaselineController(ctrl, rate_hz)


TASK = BallInBox()


class BallInBoxRunner:
    """The ball-in-box task: world, scripted teacher, schedule of starts, end of a demonstration.

    A runner (the contract in :mod:`forcelfd.task`) gives ``world``, ``schedule(n)``, ``start(labels)`` (reset
    the task for that demonstration; may add labels), ``teacher_step() -> HandleCommand``,
    ``check(max_s, tail_s)`` (None while the demonstration goes on, else its end labels),
    ``metadata()`` and ``empty()`` (the container without its contents, for identification).
    """

    name = "ball-in-box"

    def __init__(self, teleop, seed: int):
        from .ball_in_box import initial_positions, make_world
        from .rollout import ball_in_box_view
        from .teacher import BallInBoxTeacher

        self._view = ball_in_box_view  # teacher_step's (an import statement there costs each millisecond)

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
        return self.teacher.step(self.world.time_ns, self._view(self.world, self.task))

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
        return {"name": self.name, "box": jsonable(asdict(self.task.config)), "action": TASK.action}

    def empty(self) -> None:
        """Take the ball out (the container is identified empty): it rests on the floor out of
        the arm's reach until the next :meth:`start` puts it back."""
        import mujoco

        from .ball_in_box import BALL_BODY

        m, d = self.world.model, self.world.data
        joint = m.body_jntadr[m.body(BALL_BODY).id]
        a, v = m.jnt_qposadr[joint], m.jnt_dofadr[joint]
        d.qpos[a : a + 7] = (1.5, -1.5, self.task.config.ball_radius_m, 1.0, 0.0, 0.0, 0.0)
        d.qvel[v : v + 6] = 0.0
        mujoco.mj_forward(m, d)


class BallTrials(TrialRunner):
    """Ball-in-box: starts 1..10 or "random"; the end labels carry ``start_xy`` (box frame, m);
    the scene is the ball's position (a stall: it moved less than 2 mm)."""

    STALL_SCENE = 0.002  # m

    def end_labels(self) -> dict:
        return {"start_xy": [round(float(v), 5) for v in self.inner.task.start_xy]}

    def scene(self) -> np.ndarray:
        return self.inner.task.ball_position_box(self.world)
