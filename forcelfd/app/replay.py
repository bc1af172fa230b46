"""Reproduce: a policy (or a baseline) in the teacher's place, in the teleoperation loop.

A trial runs the same 1 kHz :class:`forcelfd.loop.Loop` as ``forcelfd teleop``, built by
:class:`forcelfd.app.teach.TeachSession`: simulated CAN nodes, F/T driver, payload
compensation, CLS FIR, force rendering, safety supervisor and session writer.  Only the
command source changes: :class:`forcelfd.control.PolicySource` takes the place of the
``TeleopMapping`` (``pipeline.teleop``), and the haptic handle rests untouched (nobody holds
it; its clutch stays released).  The task's trial runner (:meth:`forcelfd.task.Task.trials`)
scores each trial: ``success``, ``time_s`` from the trial's start (world time) and
``outcome`` (``success``, ``timeout``, ``held``, ``stalled``; pouring ``missed``).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..control import InputNovelty, PolicyController, PolicySource
from ..errors import ConfigError, check_number
from ..gmr import valid_transition_floor
from ..registry import get_task
from ..session import OutputFile
from ..task import STALL_S, jsonable
from ..teleop import compiled_available
from .teach import IK_CHOICES, TeachConfig, TeachSession

CONTROLLERS = ("policy", "teacher", "hand-coded", "random")


@dataclass(frozen=True)
class ReplayConfig:
    """One trial's settings (SI units).

    ``max_trial_s``: a trial that has not succeeded by then is a ``timeout``; ``tail_s``: how
    long a successful trial goes on after the ball is out (the session keeps recording).
    ``confidence_threshold``: in [0, 1); 0 disables the hold.  ``hold_after_s``: how long the
    confidence must stay below it before the arm holds.  ``give_up_s``: a hold this long ends
    the trial (outcome ``held``).  ``workspace_rad``: every joint stays this close to its
    start (a cell's software limit; None: the task's, ``Task.workspace_rad``: the ball-in-box
    demonstrations stay within 0.2 rad, the pouring teacher tilts up to 2.9 rad).
    ``push_world_n`` (3,) N and ``push_s`` (start, end): an external force on the container
    in world axes during that window (someone pushes the box: an input no demonstration had).
    ``stall_s``: a trial in which the ball moved less than 2 mm and no commanded joint more
    than 0.02 rad (about a degree) for this long ends as ``stalled`` (0: never): the
    demonstrations take the ball out in 1.5 to 5 s.  It saves the time of trials that have
    stopped, and it can cost a success: the default ball-in-box policy's 4 stalls of 200 random
    starts were slow creeps (0.001-0.003 rad/s on q6) that took the ball out 11-24 s in with
    the rule off (docs/notes/2026-12-24-eventually-at-300-s.md).  ``payload``: the
    container's payload file (``forcelfd identify``, or :func:`identify_payload_file`); None: every session identifies it first
    in the simulated world (about 5 s of simulation).  ``ik``: the teleop step of the
    scripted teacher's trials: "compiled" (``forcelfd._ikstep``; ConfigError when it is not
    built), "python" (the reference) or "auto" (the default: compiled when built).  The two
    agree to rounding over whole trials (``tests/test_replay_speed.py``: the same outcomes and
    times, commands within 1e-12 rad), and the compiled step makes a teacher's trial about 15 %
    faster (docs/benchmarks.md, "replay").  ``serviced_link``: the simulated nodes' link to
    their drivers (:class:`forcelfd.app.teach.TeachConfig`'s: "direct", the default, "linked"
    or "virtual", python-can's virtual bus; the same trial bit for bit).
    """

    task: str = "ball-in-box"
    max_trial_s: float = 20.0
    tail_s: float = 0.0
    confidence_threshold: float = 1e-3
    hold_after_s: float = 0.3
    give_up_s: float = 2.0
    workspace_rad: float | None = None
    push_world_n: tuple = (0.0, 0.0, 0.0)
    push_s: tuple = (0.0, 0.0)
    stall_s: float = STALL_S
    payload: str | None = None
    ik: str = "auto"
    serviced_link: str = "direct"

    @property
    def ik_step(self) -> str:
        """The teacher's teleop step that runs: "compiled" or "python" (``ik``)."""
        return ("compiled" if compiled_available() else "python") if self.ik == "auto" else self.ik

    def __post_init__(self):
        task = get_task(self.task)
        if self.ik not in IK_CHOICES:
            raise ConfigError(f"unknown teleop step {self.ik!r}; choose one of {', '.join(IK_CHOICES)}")
        if self.workspace_rad is None:
            object.__setattr__(self, "workspace_rad", task.workspace_rad)
        for name in ("max_trial_s", "hold_after_s", "give_up_s", "workspace_rad"):
            check_number(getattr(self, name), f"ReplayConfig.{name}")
        if not (isinstance(self.stall_s, (int, float)) and 0 <= self.stall_s < math.inf):
            raise ConfigError(f"ReplayConfig.stall_s must be >= 0, got {self.stall_s!r}")
        if not (0 <= self.confidence_threshold < 1):
            raise ConfigError(f"confidence_threshold must be in [0, 1), got {self.confidence_threshold!r}")
        push = np.asarray(self.push_world_n, dtype=float)
        window = np.asarray(self.push_s, dtype=float)
        if push.shape != (3,) or window.shape != (2,) or not np.all(np.isfinite(np.r_[push, window])):
            raise ConfigError("push_world_n must be 3 finite numbers and push_s (start, end) 2")
        if not task.pushable and window[1] > window[0]:
            raise ConfigError(f"the push disturbance pushes a container; the {self.task} task has none to push")


# --------------------------------------------------------------------------- controllers


@dataclass(frozen=True)
class ControllerSpec:
    """What takes the teacher's place (picklable: built in the worker that runs the trial).

    ``kind``: "policy" (``policy``: path of a policy file; ``regression``: override the file's
    ``gmra``/``gmr``; ``transition_floor``: override the file's, :class:`forcelfd.gmr.GMRa`), "teacher" (the scripted teacher through the teleop mapping),
    "hand-coded" or "random" (``rate_hz``: their tick rate).  ``name``: label in tables.
    """

    kind: str = "policy"
    policy: str | None = None
    regression: str | None = None
    rate_hz: float = 50.0
    name: str = ""
    transition_floor: float | None = None

    def __post_init__(self):
        if self.kind not in CONTROLLERS:
            raise ConfigError(f"controller must be one of {', '.join(CONTROLLERS)}, got {self.kind!r}")
        if (self.kind == "policy") != (self.policy is not None):
            raise ConfigError("a policy controller needs a policy file, and only it takes one")
        if self.regression not in (None, "gmra", "gmr", "switch", "roger"):
            raise ConfigError(f"regression must be gmra, gmr, switch or roger, got {self.regression!r}")
        if self.transition_floor is not None:
            if self.kind != "policy":
                raise ConfigError("a transition floor applies to a policy only")
            if not valid_transition_floor(self.transition_floor):
                raise ConfigError(f"transition_floor must be in [0, 1), got {self.transition_floor!r}")
        if not (0 < self.rate_hz <= 1000 and (1000.0 / self.rate_hz).is_integer()):
            raise ConfigError(f"rate_hz must divide 1000 Hz (e.g. 50, 100), got {self.rate_hz!r}")

    @property
    def label(self) -> str:
        return self.name or (f"{self.kind}:{self.regression}" if self.regression else self.kind)

    def build(self, session):
        """The controller for ``session`` (a :class:`ReplaySession`), None for the teacher."""
        if self.kind == "teacher":
            return None
        if self.kind == "policy":
            from ..policy import Policy

            policy = Policy.load(self.policy, task=session.replay.task)
            if self.regression and self.regression != policy.regression:
                policy = replace(policy, regression=self.regression)
            if self.transition_floor is not None and self.transition_floor != policy.transition_floor:
                policy = replace(policy, transition_floor=float(self.transition_floor))
            return PolicyController(policy)
        task = self.check_task(session.replay.task)
        return task.baseline(self.kind, session, self.rate_hz)

    def check_task(self, task_name: str):
        """The registered task ``task_name``; ConfigError when this controller is a baseline it
        does not have (a command checks it before anything runs, the trial again)."""
        task = get_task(task_name)
        if self.kind not in ("policy", "teacher") and self.kind not in task.baselines:
            raise ConfigError(f"the {self.kind} controller is not a baseline of {task.name} "
                              f"({', '.join(task.baselines) or 'it has none'})")
        return task

    def describe(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v not in (None, "")}


# --------------------------------------------------------------------------- the session


class ReplaySession:
    """Trials of ``spec``'s controller in a :class:`forcelfd.app.teach.TeachSession` (the
    teleop loop, devices and recorder, unchanged): the controller's :class:`PolicySource`
    becomes the pipeline's command source and the runner is wrapped in the task's
    :class:`forcelfd.task.TrialRunner`.

    ``seed`` seeds the world resets, the sensor model and the controller; ``out``: the
    session file of the trials, a path or a reserved :class:`forcelfd.session.OutputFile`
    (None: not recorded).  Use as a context manager.
    """

    def __init__(self, spec: ControllerSpec, config: ReplayConfig = ReplayConfig(), seed: int = 0,
                 out: Path | OutputFile | None = None, capture=None, live: int | None = None,
                 overwrite: bool = False):
        self.spec, self.replay, self.seed = spec, config, seed
        self.session = s = TeachSession(TeachConfig(task=config.task, seed=seed, max_demo_s=config.max_trial_s,
                                                    tail_s=config.tail_s, payload=config.payload, capture=capture,
                                                    capture_overwrite=overwrite, live=live, ik=config.ik_step,
                                                    serviced_link=config.serviced_link), out)
        self.world, self.task = s.world, s.runner.task
        try:
            controller = spec.build(self)
        except BaseException:
            s.close()  # no connected device or node thread left behind, as TeachSession's own build
            raise
        self.source = None
        if controller is not None:
            self.source = PolicySource(controller, s.arm_model, s.teleop_config, config, s.pipeline.R_world_sensor)
            s.pipeline.teleop = self.source  # the policy takes the teacher's place
            # each cycle's signals, before the session's own end-of-cycle check (a cycle listener)
            s.loop.add_cycle_listener(lambda loop, rec: self.source.observe(rec["wrench_ext"], rec["q"]))
        # serviced_link is how frames travel, not what the trial computes: every link, the same file
        recorded = {k: v for k, v in asdict(config).items() if k != "serviced_link"}
        s.recorder.add_metadata("replay", {"controller": spec.describe(), **jsonable(recorded)})
        if config.push_s[1] > config.push_s[0]:
            s.clock.add_stepper(self._push)

    def _push(self, t_ns: int) -> None:
        """The external force on the container for the next world step (world time)."""
        lo, hi = self.replay.push_s
        on = lo * 1e9 <= self.world.time_ns < hi * 1e9
        self.world.data.xfrc_applied[self.task.box_body_id, :3] = self.replay.push_world_n if on else 0.0

    def trials(self, starts, seeds) -> list[dict]:
        """Run one trial per ``(start, seed)`` (the task's ``start_label``; ball-in-box: start
        1..10 or "random", drawn from the seed; pouring: the fill level in ml, a bottle packed
        from the seed)."""
        task = get_task(self.replay.task)
        labels = [{"task": self.replay.task, **task.trial_labels(s, k), "trial": i, "controller": self.spec.label}
                  for i, (s, k) in enumerate(zip(starts, seeds))]
        self.session.runner = task.trials(self.session.runner, self.source, labels, self.replay.stall_s)
        self.session.record(len(labels))
        return self.session.results

    def close(self) -> dict:
        return self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def identify_payload_file(path, task: str = "ball-in-box", seed: int = 0, overwrite: bool = True) -> Path:
    """Identify the empty container once in the simulated world (through the F/T node and
    driver, as :class:`forcelfd.app.teach.TeachSession` does) and write its payload file, so that
    a run's trials share one identification as a lab's would.  ``overwrite``: replace an
    existing file (a run replaces its own; ``forcelfd replay`` passes its ``--overwrite``)."""
    with OutputFile(path, overwrite=overwrite, error=ConfigError) as reserved:
        with TeachSession(TeachConfig(task=task, seed=seed)) as session:
            session.identified.save(reserved.part)
    return reserved.path


# --------------------------------------------------------------------------- one trial


@dataclass(frozen=True)
class TrialSpec:
    """One trial, self-contained (what a worker process receives).

    ``start``: 1..10 or "random"; ``seed``: the trial's own seed (world, sensor, controller);
    ``out``: its session file or None; ``keep``: "all", or "failures" (the file of a
    successful trial is removed); ``labels``: carried into the result (experiment, ...);
    ``overwrite``: replace an existing ``out`` (a run replaces its own trials' files;
    ``forcelfd replay`` checks before any trial runs and passes its ``--overwrite``).
    """

    controller: ControllerSpec
    start: object
    seed: int
    config: ReplayConfig = field(default_factory=ReplayConfig)
    out: str | None = None
    keep: str = "all"
    labels: dict = field(default_factory=dict)
    overwrite: bool = True
    capture: str | None = None  # a folder for the trial's ft.blf and haptic.blf (removed with the session)
    live: int | None = None  # the live view's port (one trial at a time)


def run_trial(spec: TrialSpec) -> dict:
    """Run one trial in a fresh session; the result dict has the labels, ``success``,
    ``time_s``, ``outcome``, the hold statistics, ``session`` and ``wall_s``."""
    t0 = time.perf_counter()
    out = None if spec.out is None else Path(spec.out)
    reserved = None if out is None else OutputFile(out, overwrite=spec.overwrite)
    try:
        session = ReplaySession(spec.controller, spec.config, seed=spec.seed, out=reserved, capture=spec.capture,
                                live=spec.live, overwrite=spec.overwrite)
    except BaseException:
        if reserved is not None:
            reserved.discard()
        raise
    with session:
        result = session.trials([spec.start], [spec.seed])[0]
    kept = out is not None and not (spec.keep == "failures" and result["success"])
    if out is not None and not kept:
        out.unlink(missing_ok=True)
        for blf in (Path(spec.capture).glob("*.blf") if spec.capture else ()):
            blf.unlink()
        if spec.capture and Path(spec.capture).is_dir() and not any(Path(spec.capture).iterdir()):
            Path(spec.capture).rmdir()
    result = {**result, **spec.labels, "seed": spec.seed, "session": spec.out if kept else None,
              "wall_s": round(time.perf_counter() - t0, 2)}
    result.pop("teacher_seed", None)
    result.pop("demo", None)
    return result


def trial_key(spec: TrialSpec, digests: dict | None = None) -> tuple:
    """What decides a trial's course: the controller (a policy by
    :func:`forcelfd.policy.behaviour_digest`, not its path or name), the start, the seed and
    the configuration; not where it is written or how it is labelled.  Two specs with the same
    key run the same trial.  ``digests``: a cache of policy path -> digest."""
    from ..policy import behaviour_digest

    c = spec.controller
    policy = None
    if c.policy is not None:
        cache = {} if digests is None else digests
        policy = cache.get(c.policy) or cache.setdefault(c.policy, behaviour_digest(c.policy))
    return (c.kind, policy, c.regression, c.rate_hz, c.transition_floor, repr(spec.start), spec.seed,
            repr(spec.config), spec.keep, spec.capture, spec.live)


def run_trials_once(specs: list[TrialSpec], n_jobs: int = 2, backend: str = "loky", label: str = "trials",
                    address: str | None = None, progress: bool = True) -> list[dict]:
    """:func:`run_trial` of every spec, in order, on ``n_jobs`` workers, each distinct trial
    (:func:`trial_key`) run once: a spec whose trial another spec already runs gets that
    trial's result with its own labels and controller name, ``wall_s`` 0, ``session`` the
    other's file and ``same_trial_as`` naming it.  Results are what running each would give:
    the trials are deterministic in their key."""
    from ..parallel import run_parallel

    digests: dict = {}
    first: dict = {}
    unique: list[TrialSpec] = []
    index = []
    for spec in specs:
        key = trial_key(spec, digests)
        if key not in first:
            first[key] = len(unique)
            unique.append(spec)
        index.append(first[key])
    done = run_parallel(run_trial, unique, n_jobs, backend, progress=progress, label=label, address=address)
    out = []
    for spec, j in zip(specs, index):
        twin = unique[j]
        if twin is spec:
            out.append(done[j])
            continue
        r = {**done[j], **spec.labels, "wall_s": 0.0,
             "same_trial_as": {"controller": twin.controller.label, **twin.labels}}
        if "controller" in done[j]:
            r["controller"] = spec.controller.label
        out.append(r)
    return out


__all__ = ["CONTROLLERS", "ControllerSpec", "InputNovelty", "PolicyController", "PolicySource", "ReplayConfig",
           "ReplaySession", "TrialSpec", "identify_payload_file", "run_trial", "run_trials_once", "trial_key"]
