"""The scripted teacher as DAgger's expert (``forcelfd teach --dagger``; the contract:
:meth:`forcelfd.task.Task.expert`).

DAgger (Ross, Gordon and Bagnell 2011) rolls out the learner and asks the expert, at every
state the learner visits, what it would do there.  Here the expert is the task's scripted
teacher: it watches the trial as it does when it intervenes (one reaction delay late), its
hand state follows what it sees while the learner has the arm (the intervening teacher's
``follow``), so its strategy decides from where the learner put the task; its label is its
hand's **rate command** at that moment (what its hand is about to do, before the hand's own
lag and tremor) carried through a copy of the session's teleop mapping from the arm's
current pose: the joint velocity its hand would command over the next tick, with the
mapping's damped IK, velocity bound and clamps.

:class:`BallExpert`: ball-in-box (its teacher's (pitch, roll) rate command).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from forcelfd.interfaces import HandleCommand


class BallExpert:
    """Ball-in-box's expert: ``teacher`` a :class:`tasks.teacher.BallInBoxTeacher`; ``watch``
    its :class:`tasks.interventions.BallIntervention` (whose ``follow`` sets the hand's tilt
    to the box's seen tilt); ``arm`` the ``ArmModel``; ``teleop`` the ``TeleopConfig``."""

    def __init__(self, teacher, watch, arm, teleop):
        from forcelfd.teleop import TeleopMapping

        self.teacher, self.watch = teacher, watch
        self.mapping = TeleopMapping(arm, teleop)
        self._dt = teleop.dt_s
        self._clutch = 1 << teleop.clutch_bit
        self._R_world_device = np.asarray(teleop.R_world_device, dtype=float)

    def reset(self) -> None:
        self.watch.reset()

    def follow(self) -> None:
        self.watch.follow()

    def label(self, q, dt_s: float) -> np.ndarray:
        """The teacher's joint velocity (rad/s) over the next ``dt_s`` from the arm at ``q``:
        its hand's rate command (zero before it has seen anything, and once the ball is out)
        as a handle rotating from rest, through the teleop mapping's copy, engaged at ``q``."""
        q = np.asarray(q, dtype=float)
        t = self.teacher
        rate = np.zeros(3)
        if t.seen is not None and t.phase != "done":
            rate[:2] = t.rate
        # the teacher's belief of the mapping turns a wanted world rate into a handle rate
        # (ScriptedTeacher.handle: rotation vector R_world_device^T rv / belief)
        w_handle = self._R_world_device.T.dot(rate) / t.rotation_scale_belief
        n = max(1, int(round(dt_s / self._dt)))
        m = self.mapping
        m.reset(q)
        p = np.asarray(t.config.p_device_rest, dtype=float)
        m.step(HandleCommand(0, p, np.eye(3), self._clutch), q)  # engage: re-indexed at q, no motion
        cmd = None
        for k in range(1, n + 1):
            cmd = m.step(HandleCommand(k, p, pin.exp3(w_handle * (k * self._dt)), self._clutch), q)
        return (cmd.q_target - q) / (n * self._dt)


__all__ = ["BallExpert"]
