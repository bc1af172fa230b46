"""A live view of a running session: a Foxglove WebSocket server (foxglove-sdk) streaming the
loop's signals, decimated (docs/live.md).

``forcelfd teleop --live [PORT]``: open Foxglove, *Open connection*, ``ws://localhost:8765``.

Channels (the ROS 2 export's, as Foxglove's own schemas where it has them, JSON where not):

=========================  =======================  =====================================
topic                      schema                   from the cycle record
=========================  =======================  =====================================
``/wrench/raw`` ...        JSON ``{Fx..Tz}``        ``wrench_raw``, ``wrench_filtered``, ``wrench_ext``
``/handle/force``          JSON ``{Fx..Tz}``        ``force_cmd_device``
``/joint_states``          JSON ``{name, position, velocity}``  ``q``, ``dq``
``/loop``                  JSON                     lateness, stage times, supervisor state, demo
``/tf``                    foxglove.FrameTransforms every link on its parent, Pinocchio's FK of ``q``
``/handle/pose``           foxglove.PoseInFrame     ``p_device_handle``, ``R_device_handle``
``/wrench/arrow``          foxglove.SceneUpdate     the external force as an arrow at ``wrist_sensor``
=========================  =======================  =====================================

The 1 kHz thread pays a counter and, every ``1 / rate_hz``, a copy of the record onto a
deque of a few: :meth:`LiveView.__call__` is a :meth:`forcelfd.loop.Loop.add_cycle_listener`.
The messages are built and handed to the server (its sockets are Rust threads of their own)
by :meth:`publish`: on the wall clock in the loop's slack (``WallClock.add_slack_task``: never
at a deadline, so no other Python thread takes the interpreter lock from the loop), on the
simulated clock from a thread of its own.  When publishing falls behind, the oldest records are
dropped (``dropped``), never the loop's time.
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

from .errors import ConfigError
from .ros2 import ARROW_M_PER_N

WRENCH_FIELDS = {"/wrench/raw": "wrench_raw", "/wrench/filtered": "wrench_filtered",
                 "/wrench/external": "wrench_ext", "/handle/force": "force_cmd_device"}
_WRENCH_SCHEMA = {"type": "object", "title": "wrench [N, N m]",
                  "properties": {k: {"type": "number"} for k in ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")}}
_JOINTS_SCHEMA = {"type": "object", "title": "joint states [rad, rad/s]",
                  "properties": {"name": {"type": "array", "items": {"type": "string"}},
                                 "position": {"type": "array", "items": {"type": "number"}},
                                 "velocity": {"type": "array", "items": {"type": "number"}}}}
_LOOP_FIELDS = ("cycle", "lateness_ns", "t_read_ns", "t_compute_ns", "t_write_ns", "t_force_ns", "skipped",
                "supervisor_state", "supervisor_flags", "demo", "ft_stale", "haptic_stale")
_LOOP_SCHEMA = {"type": "object", "title": "forcelfd loop", "properties": {k: {"type": "integer"} for k in _LOOP_FIELDS}}
PENDING = 4  # records waiting to be published at most; older ones are dropped


def _require():
    try:
        import foxglove
    except ImportError as err:
        raise ConfigError('the live view needs foxglove-sdk: pip install "forcelfd[live]"') from err
    return foxglove


class LiveView:
    """A Foxglove WebSocket server on ``host:port`` (port 0: one the OS picks, :attr:`port`)
    publishing every ``round(1 / (rate_hz * period_s))``-th cycle.  ``arm``: a
    :class:`forcelfd.robot.ArmModel` for ``/tf`` (None: the UR5).  ``epoch_offset_ns``: added
    to the loop's ``t_ns`` for the messages' times (the session's wall reference; the simulated
    clock: the epoch at its start).  ``R_world_device``: the haptic device frame's orientation
    (``/tf``'s ``haptic_device``).  Close with :meth:`close`."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, rate_hz: float = 50.0, period_ns: int = 1_000_000,
                 arm=None, epoch_offset_ns: int = 0, R_world_device=None):
        if not (isinstance(rate_hz, (int, float)) and 0 < rate_hz <= 1e9 / period_ns):
            raise ConfigError(f"the live view's rate must be in (0, {1e9 / period_ns:g}] Hz, got {rate_hz!r}")
        fox = _require()
        from foxglove.channels import FrameTransformsChannel, PoseInFrameChannel, SceneUpdateChannel

        from .robot import load_arm
        from .ros2 import Kinematics, quaternion

        self.every = max(1, round(1e9 / (rate_hz * period_ns)))
        self.epoch_offset_ns = int(epoch_offset_ns)
        self.arm = arm or load_arm()
        self._kin = Kinematics(self.arm)
        self._pairs = self._kin.pairs_fixed + self._kin.pairs_moving
        self._joint_names = list(self.arm.model.names[1:])
        self._device_pose7 = None if R_world_device is None else [0.0, 0.0, 0.0, *quaternion(R_world_device)]
        self.context = fox.Context()
        try:
            self.server = fox.start_server(name="forcelfd", host=host, port=port, context=self.context)
        except Exception as err:  # noqa: BLE001 - the SDK raises its own types for a port in use
            raise ConfigError(f"the live view cannot listen on {host}:{port}: {err}") from err
        self.port = self.server.port
        ctx = self.context
        self._wrench = {t: fox.Channel(t, schema=_WRENCH_SCHEMA, context=ctx) for t in WRENCH_FIELDS}
        self._joints = fox.Channel("/joint_states", schema=_JOINTS_SCHEMA, context=ctx)
        self._loop = fox.Channel("/loop", schema=_LOOP_SCHEMA, context=ctx)
        self._tf = FrameTransformsChannel("/tf", context=ctx)
        self._pose = PoseInFrameChannel("/handle/pose", context=ctx)
        self._arrow = SceneUpdateChannel("/wrench/arrow", context=ctx)
        self.topics = [*WRENCH_FIELDS, "/joint_states", "/loop", "/tf", "/handle/pose", "/wrench/arrow"]
        self._pending: collections.deque = collections.deque()  # records as bytes
        self._dtype = None
        self._n = 0
        self.kept = self.published = self.dropped = self.errors = 0
        self.last_error = ""
        # what a publish takes: the median of the last 8 (a slack publishes only when it has that
        # much left; one publish the host interrupted does not hold the next ones back)
        self._costs: collections.deque = collections.deque([300_000], maxlen=8)
        self.skipped_slacks = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # -- the loop's thread ----------------------------------------------------------------
    def __call__(self, loop, record) -> None:
        """A cycle listener: every ``every``-th record is copied onto the pending deque."""
        self._n += 1
        if self._n < self.every:
            return
        self._n = 0
        q = self._pending
        if len(q) >= PENDING:
            q.popleft()
            self.dropped += 1
        q.append(record.tobytes())  # 0.1 us; a structured record's copy() costs microseconds
        self._dtype = record.dtype
        self.kept += 1

    # -- publishing (the loop's slack, or a thread) ---------------------------------------
    def publish(self, until_ns: int | None = None) -> int:
        """Publish the pending records (oldest first) while ``time.monotonic_ns()`` leaves
        :attr:`publish_cost_ns` before ``until_ns`` (None: all).  Returns how many."""
        q, n, clock = self._pending, 0, time.monotonic_ns
        while q:
            t0 = clock()
            if until_ns is not None and t0 + self.publish_cost_ns > until_ns:
                self.skipped_slacks += 1
                break
            try:
                self._publish(np.frombuffer(q.popleft(), dtype=self._dtype)[0])
            except Exception as err:  # noqa: BLE001 - a view must never stop the loop it watches
                self.errors += 1
                self.last_error = f"{type(err).__name__}: {err}"
            self._costs.append(clock() - t0)
            n += 1
        self.published += n
        return n

    @property
    def publish_cost_ns(self) -> int:
        """What a publish is expected to take: the median of the last 8."""
        costs = sorted(self._costs)
        return costs[len(costs) // 2]

    def slack_task(self, until_ns: int) -> None:
        """``WallClock.add_slack_task``'s form of :meth:`publish`."""
        if self._pending:
            self.publish(until_ns)

    def start_thread(self, period_s: float = 0.02) -> "LiveView":
        """Publish from a thread of its own every ``period_s`` (the simulated clock, which has no slack)."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, args=(period_s,), name="live-view", daemon=True)
            self._thread.start()
        return self

    def _run(self, period_s: float) -> None:
        while not self._stop.wait(period_s):
            self.publish()

    def _publish(self, r) -> None:
        from foxglove.messages import (ArrowPrimitive, Color, FrameTransform, FrameTransforms, Pose, PoseInFrame,
                                       Quaternion, SceneEntity, SceneUpdate, Timestamp, Vector3)

        from .ros2 import DEVICE_FRAME, SENSOR_FRAME, WORLD_FRAME, quaternion

        t = int(r["t_ns"]) + self.epoch_offset_ns
        ts = Timestamp(*divmod(t, 1_000_000_000))
        names = r.dtype.names
        for topic, field in WRENCH_FIELDS.items():
            if field in names:
                w = r[field].tolist()
                self._wrench[topic].log(dict(zip(("Fx", "Fy", "Fz", "Tx", "Ty", "Tz"), w)), log_time=t)
        self._joints.log({"name": self._joint_names, "position": r["q"].tolist(), "velocity": r["dq"].tolist()},
                         log_time=t)
        self._loop.log({k: int(r[k]) for k in _LOOP_FIELDS if k in names}, log_time=t)
        pose7 = self._kin.transforms(r["q"], self._pairs)
        if self._device_pose7 is not None:
            pose7.append((WORLD_FRAME, DEVICE_FRAME, self._device_pose7))
        self._tf.log(FrameTransforms(transforms=[
            FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                           translation=Vector3(x=x, y=y, z=z), rotation=Quaternion(x=qx, y=qy, z=qz, w=qw))
            for parent, child, (x, y, z, qx, qy, qz, qw) in pose7]), log_time=t)
        if "R_device_handle" in names:
            q = quaternion(r["R_device_handle"])
            p = r["p_device_handle"].tolist()
            self._pose.log(PoseInFrame(timestamp=ts, frame_id=DEVICE_FRAME, pose=Pose(
                position=Vector3(x=p[0], y=p[1], z=p[2]), orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))),
                log_time=t)
        if "wrench_ext" in names:
            f = r["wrench_ext"][:3]
            self._arrow.log(SceneUpdate(entities=[SceneEntity(
                timestamp=ts, frame_id=SENSOR_FRAME, id="wrench_ext",
                arrows=[_arrow(ArrowPrimitive, Pose, Vector3, Quaternion, Color, f)])]), log_time=t)

    def close(self) -> dict:
        """Stop the thread (if any) and the server; returns the counts."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        self.server.stop()
        return {"port": self.port, "kept": self.kept, "published": self.published, "dropped": self.dropped,
                "skipped_slacks": self.skipped_slacks, "errors": self.errors, "last_error": self.last_error}


def _arrow(ArrowPrimitive, Pose, Vector3, Quaternion, Color, force):
    """An arrow from the sensor origin along ``force`` (its x axis turned onto the force)."""
    f = np.asarray(force, dtype=float)
    n = float(np.linalg.norm(f))
    x = np.array([1.0, 0.0, 0.0])
    if n < 1e-9:
        q = (0.0, 0.0, 0.0, 1.0)
    else:
        u = f / n
        axis, c = np.cross(x, u), float(x @ u)
        if np.linalg.norm(axis) < 1e-12:  # along -x: half a turn about z
            q = (0.0, 0.0, 1.0, 0.0) if c < 0 else (0.0, 0.0, 0.0, 1.0)
        else:
            s = np.sqrt((1 + c) * 2)
            q = (*(axis / s), s / 2)
    length = n * ARROW_M_PER_N
    return ArrowPrimitive(pose=Pose(position=Vector3(x=0, y=0, z=0),
                                    orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])),
                          shaft_length=0.8 * length, shaft_diameter=0.004, head_length=0.2 * length,
                          head_diameter=0.01, color=Color(r=1.0, g=0.3, b=0.1, a=1.0))


__all__ = ["ARROW_M_PER_N", "LiveView", "WRENCH_FIELDS"]
