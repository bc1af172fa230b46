"""Ball-in-box: a closed plastic container with a hole in one side wall and a steel ball inside.

Box frame ``box`` (what the teacher and the numbering use): origin at the centre of the
interior floor, z up out of the floor, x towards the hole wall, y along the tool axis away
from the flange.  At the home pose it is aligned with the world axes (the box base is
horizontal): roll about box y (joint q6, the tool axis) moves the ball along x, towards or
away from the hole wall; pitch about box x (joint q5) moves it along y, along that wall.

Walls: ``x+`` holds the hole (centred at ``hole_y_m``, from the floor up to ``hole_height_m``),
``x-`` is opposite it, ``y-`` is next to the flange, ``y+`` the far wall; a lid closes the
top.  The walls of the hole wall are three box geoms (two segments and a lintel) leaving a
gap wider than the ball, so the ball leaves only through the hole.  Success: the ball's
centre is outside the container's outer volume.

Initial positions (the paper's Fig. 2): ten, numbered counter-clockwise seen from above
(x right, y up in the picture, the flange at the bottom), the ball touching the wall:
1, 2 on the far wall (right, left); 3, 4, 5 on the wall opposite the hole (top to bottom);
6, 7, 8 on the flange-side wall (left to right); 9 below and 10 above the hole on the hole
wall.  ``"random"`` draws a position uniformly on the floor (seeded).

The container and ball are realistic for the paper's setup: polypropylene (950 kg/m^3)
walls 4 mm thick around a 200 x 200 x 60 mm interior (about 0.5 kg), a 30 mm steel ball
(7850 kg/m^3, 0.111 kg) rolling with a small rolling resistance, a 45 x 40 mm hole.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from forcelfd.errors import ConfigError
from .world import BuildContext, MountConfig, PayloadBuilder, World, WorldConfig, build_world

BOX_BODY = "box"
BALL_BODY = "ball"
N_POSITIONS = 10


@dataclass(frozen=True)
class BallInBoxConfig:
    """Geometry and materials (SI units).

    ``interior_m``: (x, y, z) inside dimensions; ``wall_m``: wall, floor and lid thickness;
    ``plastic_density``: kg/m^3 of the container; ``standoff_m``: gap between the mount
    pivot and the flange-side wall; ``floor_below_axis_m``: how far the interior floor is
    below the tool axis.  ``ball_diameter_m``, ``ball_density``; ``hole_width_m``,
    ``hole_height_m`` (from the floor), ``hole_y_m`` (centre along the hole wall).
    ``friction``: MuJoCo [sliding, torsional, rolling] of the ball (rolling in m: 0.25 mm
    is a rolling-resistance coefficient of 0.017, steel on polypropylene; it holds the ball
    on slopes below about 1 degree).  ``contact_timeconst_s``: the ball's contact stiffness
    as a MuJoCo solref time constant (>= 2 steps).
    ``wall_clearance_m``: gap between the ball and the wall at the numbered positions.
    """

    interior_m: tuple = (0.20, 0.20, 0.06)
    wall_m: float = 0.004
    plastic_density: float = 950.0
    standoff_m: float = 0.0
    floor_below_axis_m: float = 0.03
    ball_diameter_m: float = 0.030
    ball_density: float = 7850.0
    hole_width_m: float = 0.045
    hole_height_m: float = 0.040
    hole_y_m: float = 0.0
    friction: tuple = (0.4, 0.002, 0.00025)
    contact_timeconst_s: float = 0.004
    wall_clearance_m: float = 0.002

    def __post_init__(self):
        lx, ly, lz = (float(v) for v in self.interior_m)
        d = self.ball_diameter_m
        if min(lx, ly, lz, self.wall_m, d, self.ball_density, self.plastic_density, self.contact_timeconst_s) <= 0:
            raise ConfigError("BallInBoxConfig sizes and densities must be positive")
        if lz <= d * 1.1 or min(lx, ly) <= 3 * d:
            raise ConfigError(f"the interior {self.interior_m} is too small for a {d} m ball")
        if self.hole_width_m <= d * 1.05 or self.hole_height_m <= d * 1.05:
            raise ConfigError(f"the hole ({self.hole_width_m} x {self.hole_height_m} m) must be wider and taller than the ball ({d} m)")
        if self.hole_height_m >= lz:
            raise ConfigError("hole_height_m must be below the lid")
        if abs(self.hole_y_m) + self.hole_width_m / 2 > ly / 2:
            raise ConfigError("the hole must lie within the hole wall")

    @property
    def ball_radius_m(self) -> float:
        return self.ball_diameter_m / 2

    @property
    def ball_mass_kg(self) -> float:
        return self.ball_density * 4.0 / 3.0 * np.pi * self.ball_radius_m**3


def initial_positions(config: BallInBoxConfig = BallInBoxConfig()) -> np.ndarray:
    """(10, 2) ball centres (x, y) in the box frame, m, for positions 1..10 (row i-1)."""
    lx, ly, _ = config.interior_m
    a = lx / 2 - config.ball_radius_m - config.wall_clearance_m
    b = ly / 2 - config.ball_radius_m - config.wall_clearance_m
    return np.array(
        [
            [0.45 * a, b],  # 1  far wall, right
            [-0.45 * a, b],  # 2  far wall, left
            [-a, 0.6 * b],  # 3  opposite wall, top
            [-a, 0.0],  # 4  opposite wall, middle
            [-a, -0.6 * b],  # 5  opposite wall, bottom
            [-0.5 * a, -b],  # 6  flange wall, left
            [0.0, -b],  # 7  flange wall, middle
            [0.5 * a, -b],  # 8  flange wall, right
            [a, -0.6 * b],  # 9  hole wall, below the hole
            [a, 0.6 * b],  # 10 hole wall, above the hole
        ]
    )


class BallInBox(PayloadBuilder):
    """The container (under the compliant mount) and, with ``with_ball``, the free ball.

    Choose the next start with :meth:`set_start` (a position number 1..10, ``"random"`` or an
    (x, y) in the box frame) before :meth:`World.reset`.  Queries read the world's current
    kinematics, i.e. the instant of ``world.sample``.
    """

    name = "ball-in-box"

    def __init__(self, config: BallInBoxConfig | None = None, with_ball: bool = True):
        self.config = config or BallInBoxConfig()
        self.with_ball = with_ball
        self._start: object = 1
        self.start_xy = initial_positions(self.config)[0]
        self._rest_depth_m: float | None = None
        c = self.config
        self._outer = (c.interior_m[0] / 2 + c.wall_m, c.interior_m[1] / 2 + c.wall_m, c.interior_m[2] + c.wall_m, c.wall_m)

    # -- building ----------------------------------------------------------------------
    def add_to(self, ctx: BuildContext) -> None:
        c = self.config
        lx, ly, lz = c.interior_m
        t = c.wall_m
        # MuJoCo's soft friction lets a ball creep down slopes its rolling resistance should
        # hold (about 8 mm/s on a 6 mrad slope).  An elliptic cone, impratio 10 and a harder
        # ball contact (solimp) bring that below 0.15 mm/s; noslip iterations would stop it
        # fully but cost about a third of the step.
        ctx.spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        ctx.spec.option.impratio = max(ctx.spec.option.impratio, 10.0)
        # Box frame in the payload (sensor-axes) frame: world-aligned at home.
        R_pb = ctx.R_world_payload_home.T
        p_pb = R_pb @ np.array([0.0, c.standoff_m + t + ly / 2, -c.floor_below_axis_m])
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, R_pb.flatten())
        box = ctx.payload_body.add_body(name=BOX_BODY, pos=list(p_pb), quat=list(quat))
        box.add_site(name="box_origin", size=[0.005, 0, 0])
        for name, pos, half in self._wall_geoms():
            box.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=list(pos),
                size=list(half),
                density=c.plastic_density,
                rgba=[0.2, 0.45, 0.85, 0.35 if name == "box_lid" else 0.8],
            )
        if self.with_ball:
            ball = ctx.spec.worldbody.add_body(name=BALL_BODY, pos=[0, 0, -1])
            ball.add_freejoint(name="ball_free")
            ball.add_geom(
                name="ball",
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[c.ball_radius_m, 0, 0],
                density=c.ball_density,
                condim=6,
                friction=list(c.friction),
                priority=1,  # the ball's friction, not the mix, governs its contacts
                # Stiff contact (time constant 4 steps): the default 20 ms would be a spring
                # near the mount's 7.5 Hz and couple with it.
                solref=[c.contact_timeconst_s, 1.0],
                solimp=[0.99, 0.995, 0.001, 0.5, 2.0],
                rgba=[0.75, 0.75, 0.78, 1],
            )

    def _wall_geoms(self):
        """(name, centre (3,), half sizes (3,)) of the box geoms in the box frame."""
        c = self.config
        lx, ly, lz = c.interior_m
        t = c.wall_m
        X, Y = lx / 2 + t, ly / 2 + t  # outer half extents
        geoms = [
            ("box_floor", (0, 0, -t / 2), (X, Y, t / 2)),
            ("box_lid", (0, 0, lz + t / 2), (X, Y, t / 2)),
            ("wall_y-", (0, -ly / 2 - t / 2, lz / 2), (X, t / 2, lz / 2)),
            ("wall_y+", (0, ly / 2 + t / 2, lz / 2), (X, t / 2, lz / 2)),
            ("wall_x-", (-lx / 2 - t / 2, 0, lz / 2), (t / 2, ly / 2, lz / 2)),
        ]
        xw = lx / 2 + t / 2
        y0, y1 = c.hole_y_m - c.hole_width_m / 2, c.hole_y_m + c.hole_width_m / 2
        geoms.append(("wall_x+_a", (xw, (-ly / 2 + y0) / 2, lz / 2), (t / 2, (y0 + ly / 2) / 2, lz / 2)))
        geoms.append(("wall_x+_b", (xw, (y1 + ly / 2) / 2, lz / 2), (t / 2, (ly / 2 - y1) / 2, lz / 2)))
        h = c.hole_height_m
        geoms.append(("lintel", (xw, c.hole_y_m, (h + lz) / 2), (t / 2, c.hole_width_m / 2, (lz - h) / 2)))
        return geoms

    def mount_inertia_extra(self, world: World) -> float:
        """The ball at the floor centre, as a point mass about the mount hinge."""
        if not self.with_ball:
            return 0.0
        c = self.config
        d = world.data
        R_wb, p_wb = self.pose_world_box(world)
        r = p_wb + R_wb @ np.array([0.0, 0.0, c.ball_radius_m]) - d.xanchor[world.model.joint("mount_hinge").id]
        axis = d.xaxis[world.model.joint("mount_hinge").id]
        r_perp = r - axis * (axis @ r)
        return c.ball_mass_kg * float(r_perp @ r_perp) + 0.4 * c.ball_mass_kg * c.ball_radius_m**2

    def bind(self, world: World) -> None:
        m = world.model
        self.box_body_id = m.body(BOX_BODY).id
        if self.with_ball:
            self.ball_body_id = m.body(BALL_BODY).id
            j = m.joint("ball_free").id
            self._ball_qadr = m.jnt_qposadr[j]
            self._ball_vadr = m.jnt_dofadr[j]

    # -- episodes ----------------------------------------------------------------------
    def set_start(self, start) -> None:
        """Next start: position number 1..10, ``"random"``, or (x, y) m in the box frame."""
        if isinstance(start, str):
            if start != "random":
                raise ConfigError(f"start must be 1..10, 'random' or (x, y); got {start!r}")
        elif np.ndim(start) == 0:
            if int(start) != start or not 1 <= int(start) <= N_POSITIONS:
                raise ConfigError(f"initial position must be 1..{N_POSITIONS}, got {start!r}")
            start = int(start)
        else:
            xy = np.asarray(start, dtype=float)
            if xy.shape != (2,) or not np.all(np.isfinite(xy)) or not self._inside_floor(xy):
                raise ConfigError(f"start (x, y) must be a finite point on the box floor, got {start!r}")
            start = xy
        self._start = start

    def _inside_floor(self, xy) -> bool:
        c = self.config
        lim = np.array(c.interior_m[:2]) / 2 - c.ball_radius_m
        return bool(np.all(np.abs(xy) <= lim + 1e-12))

    def reset(self, world: World, rng: np.random.Generator) -> None:
        if not self.with_ball:
            return
        c = self.config
        if isinstance(self._start, str):
            lim = np.array(c.interior_m[:2]) / 2 - c.ball_radius_m - c.wall_clearance_m
            xy = rng.uniform(-lim, lim)
        elif isinstance(self._start, int):
            xy = initial_positions(c)[self._start - 1]
        else:
            xy = self._start
        self.start_xy = np.array(xy, dtype=float)
        if self._rest_depth_m is None:
            self._rest_depth_m = self._measure_rest_depth(world)
        self.follow(world)

    def _measure_rest_depth(self, world: World) -> float:
        """How far the soft contact lets the resting ball sink into the floor (tens of um),
        measured once, so each episode starts with the contact already carrying the ball."""
        d = world.data
        saved = (d.qpos.copy(), d.qvel.copy(), d.ctrl.copy(), d.time)
        self._rest_depth_m = 0.0
        self.follow(world)
        for _ in range(300):
            mujoco.mj_step(world.model, d)
        mujoco.mj_kinematics(world.model, d)
        depth = self.config.ball_radius_m - float(self.ball_position_box(world)[2])
        d.qpos[:], d.qvel[:], d.ctrl[:] = saved[:3]
        d.time = saved[3]
        mujoco.mj_kinematics(world.model, d)
        return depth

    def follow(self, world: World) -> None:
        """The ball at rest on the floor at ``start_xy`` (touching: no drop at the start)."""
        if not self.with_ball:
            return
        p_box = np.array([self.start_xy[0], self.start_xy[1], self.config.ball_radius_m - (self._rest_depth_m or 0.0)])
        R_wb, p_wb = self.pose_world_box(world)
        d = world.data
        d.qpos[self._ball_qadr : self._ball_qadr + 3] = p_wb + R_wb @ p_box
        d.qpos[self._ball_qadr + 3 : self._ball_qadr + 7] = [1, 0, 0, 0]
        d.qvel[self._ball_vadr : self._ball_vadr + 6] = 0.0

    def resting_loads(self, world: World) -> list:
        """The ball's weight on the box floor, at its centre."""
        if not self.with_ball:
            return []
        weight = self.config.ball_mass_kg * world.model.opt.gravity
        point = world.data.qpos[self._ball_qadr : self._ball_qadr + 3].copy()
        return [(weight, point, self.box_body_id)]

    # -- queries (at the world's current kinematics) ------------------------------------
    def pose_world_box(self, world: World) -> tuple[np.ndarray, np.ndarray]:
        """(R_world_box (3, 3), p_world_box (3,) m)."""
        d = world.data
        return d.xmat[self.box_body_id].reshape(3, 3).copy(), d.xpos[self.box_body_id].copy()

    def ball_position_box(self, world: World) -> np.ndarray:
        """(3,) the ball centre in the box frame, m."""
        d = world.data  # (views, not pose_world_box's copies: this runs every millisecond)
        return d.xmat[self.box_body_id].reshape(3, 3).T @ (d.xpos[self.ball_body_id] - d.xpos[self.box_body_id])

    def ball_velocity_box(self, world: World) -> np.ndarray:
        """(3,) the ball centre's world velocity expressed in box axes, m/s (current state)."""
        R_wb, _ = self.pose_world_box(world)
        return R_wb.T @ world.data.qvel[self._ball_vadr : self._ball_vadr + 3]

    def ball_outside(self, world: World, ball_box=None) -> bool:
        """Success: the ball centre (``ball_box``, default: computed) is outside the
        container's outer volume."""
        p = self.ball_position_box(world) if ball_box is None else ball_box
        x, y, z = np.asarray(p, dtype=float).tolist()
        X, Y, Z, t = self._outer
        return abs(x) > X or abs(y) > Y or z < -t or z > Z


def recommended_teleop(**overrides):
    """The ``forcelfd.teleop.TeleopConfig`` this task wants: more IK damping than the default.

    The home pose is the UR5's wrist singularity (q5 = 0: the wrist_1 and wrist_3 axes are
    parallel, which any pose with the tool axis and the q5 axis both horizontal is).  The
    damped least squares then turns the handle's tremor about the singular direction into
    large, opposite q4/q6 motions (0.3 rad/s std at damping 0.01, 0.05 at 0.1) whose inertial
    wrench swamps the ball's; damping 0.1 keeps the demonstrations clean and still tracks the
    teacher's tilts (tests/test_teacher.py).
    """
    from forcelfd.teleop import TeleopConfig

    return TeleopConfig(**{"ik_damping": 0.1, **overrides})


def make_world(
    world_config: WorldConfig | None = None,
    config: BallInBoxConfig | None = None,
    with_ball: bool = True,
    compliant: bool | None = None,
) -> tuple[World, BallInBox]:
    """The ball-in-box world and its builder (``compliant`` overrides the mount's setting)."""
    wc = world_config or WorldConfig()
    if compliant is not None and compliant != wc.mount.compliant:
        m = wc.mount
        wc = WorldConfig(**{**wc.__dict__, "mount": MountConfig(**{**m.__dict__, "compliant": compliant})})
    task = BallInBox(config, with_ball=with_ball)
    return build_world(wc, task), task
