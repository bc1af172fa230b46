"""The pouring task: a bottle of granular "fluid" held by the arm, a glass at a fixed pose.

The paper's bottle held tiny metal spheres standing in for a liquid; here the fluid is
``FluidConfig.n_particles`` free MuJoCo spheres, each standing for a fixed volume
``full_ml / n_particles`` of bulk fluid.  Every volume the task reports is a particle count
times that volume:

* ``fill_ml``: particles inside the bottle (centre inside its body, conical shoulder or neck);
* ``poured_ml``: particles that came into the glass (centre inside its inner cylinder);
* ``spilled_ml``: particles that left the bottle and fell below the glass rim outside it;
* ``in_flight_ml``: the rest (out of the bottle, above the rim, not in the glass).

The four partition the particles in play; that what the counts say left the bottle did
leave it is checked against the wrist's static weight (tests).  Between drinks
:meth:`PouringTask.new_glass` empties the glass and the floor (a fresh glass): those
particles are parked, resting apart on a tray far from the arm, where MuJoCo's sleeping
takes them out of the computation; the bottle keeps its particles, so the fill level falls
from drink to drink.  :meth:`PouringTask.reset` fills the bottle to any level (seeded
packing) and lets it settle at the start pose.

Geometry (see tasks/README.md, "Pouring").  The bottle is a child body of the world's
compliant ``payload`` body (so the sensor carries it, fluid forces enter through contacts);
its axis is vertical at the home pose and it stands in front of the flange on the tool
axis, so q6 (the wrist_3 joint, the paper's pouring joint, about the horizontal tool axis)
tilts it towards -x of the world.  Walls are rings of box geoms with a conical shoulder and
a neck.
The glass is a static body at a fixed pose under the mouth's path.  Particle contacts are
frictionless (condim 1, a fluid); the glass and the parking tray have friction so what
lands there comes to rest.

The world's options are changed for this scene (the builder owns them, ``SolverConfig``):
the CG solver (Newton's Hessian over hundreds of particle dofs costs far more), 20
iterations at most, tolerance 1e-4, midphase off and sleeping on (resting particles in the
glass and on the tray cost nothing).  Measured in the ``sim`` bench section.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from forcelfd.errors import ConfigError
from forcelfd.tasks.world import BuildContext, MountConfig, PayloadBuilder, World, WorldConfig, build_world

# The pouring start pose: base turned a quarter, forearm level, wrist_2 axis vertical, so
# the tool axis (q6) is horizontal along world +y and no other joint's axis is parallel to
# it: a tilt about the tool axis is q6 alone (at the ball-in-box home pose wrist_1 is
# parallel to wrist_3 and differential IK would share the tilt between them).  With the
# bottle in front of the flange along world +y, its weight acts on the sensor as Fz and Tx
# of the world frame (the paper's robot frame) and the fluid's sideways motion as Ty.
POUR_HOME_Q = (math.pi / 2, -math.pi / 2, math.pi / 2, 0.0, math.pi / 2, 0.0)
# At that pose sensor x is horizontal and perpendicular to the tool axis: the mount nods.
POUR_MOUNT_AXIS = (1.0, 0.0, 0.0)


def pouring_world_config(**mount) -> WorldConfig:
    """The world for pouring: :data:`POUR_HOME_Q` and a mount hinge about sensor x."""
    return WorldConfig(q_home=POUR_HOME_Q, mount=MountConfig(axis_sensor=POUR_MOUNT_AXIS, **mount))


def _positive(owner: str, **values) -> None:
    for name, v in values.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ConfigError(f"{owner}.{name} must be a finite number > 0, got {v!r}")


@dataclass(frozen=True)
class BottleConfig:
    """A carafe made of box geoms, in metres.

    ``inner_radius_m``: radius of the body's inner polygon (inscribed circle).
    ``body_height_m``: inner floor to shoulder; ``shoulder_height_m``: the conical shoulder
    from the body's radius to the neck's; ``neck_radius_m`` / ``neck_height_m``: the
    opening (inscribed radius) and the neck's length above the shoulder.
    ``wall_m``: wall thickness; ``n_sides``: polygon sides of the rings.
    ``floor_below_axis_m``: the inner floor's distance below the q6 axis at home.
    ``axis_offset_m``: bottle axis distance from the compliant hinge along the tool axis.
    ``mass_kg``: the empty bottle (spread over the wall geoms by volume).
    """

    inner_radius_m: float = 0.045
    body_height_m: float = 0.09
    shoulder_height_m: float = 0.03
    neck_radius_m: float = 0.038
    neck_height_m: float = 0.025
    wall_m: float = 0.004
    floor_m: float = 0.01
    n_sides: int = 8
    floor_below_axis_m: float = 0.085
    axis_offset_m: float = 0.06
    mass_kg: float = 0.25

    def __post_init__(self):
        _positive("BottleConfig", inner_radius_m=self.inner_radius_m, body_height_m=self.body_height_m,
                  shoulder_height_m=self.shoulder_height_m,
                  neck_radius_m=self.neck_radius_m, neck_height_m=self.neck_height_m, wall_m=self.wall_m, floor_m=self.floor_m,
                  floor_below_axis_m=self.floor_below_axis_m, axis_offset_m=self.axis_offset_m,
                  mass_kg=self.mass_kg)
        if not (isinstance(self.n_sides, int) and 6 <= self.n_sides <= 32):
            raise ConfigError(f"BottleConfig.n_sides must be an integer in 6..32, got {self.n_sides!r}")
        if self.neck_radius_m >= self.inner_radius_m:
            raise ConfigError("BottleConfig.neck_radius_m must be smaller than inner_radius_m")
        if self.axis_offset_m <= self.inner_radius_m + self.wall_m:
            raise ConfigError("BottleConfig.axis_offset_m must clear the bottle's radius and wall")

    @property
    def mouth_height_m(self) -> float:
        """The mouth's height above the inner floor."""
        return self.body_height_m + self.shoulder_height_m + self.neck_height_m


@dataclass(frozen=True)
class FluidConfig:
    """The granular fluid.

    ``n_particles``: spheres of a full bottle; ``full_ml``: the bulk volume they stand for
    (a full bottle), so one particle is ``full_ml / n_particles`` ml.
    ``radius_m``: sphere radius; ``density_kg_m3``: of the sphere material (glass beads by
    default: the paper's metal spheres would be 7850).
    ``jitter_m``: random offset of the initial lattice (the seeded packing).
    ``size_spread``: radii are spread uniformly over ``radius_m * (1 +- size_spread)`` (fixed
    per model, drawn from ``size_seed``): a monodisperse packing crystallises, jams and then
    leaves the bottle in avalanches.  Every particle keeps the same volume and mass (it
    stands for a parcel of fluid; its sphere is a modelling device), so the density of the
    sphere material varies around ``density_kg_m3``.
    """

    n_particles: int = 75
    full_ml: float = 500.0
    radius_m: float = 0.0099
    density_kg_m3: float = 2500.0
    jitter_m: float = 0.0015
    size_spread: float = 0.15
    size_seed: int = 0

    def __post_init__(self):
        if not (0.0 <= self.size_spread <= 0.4):
            raise ConfigError(f"FluidConfig.size_spread must be in [0, 0.4], got {self.size_spread!r}")
        if not (isinstance(self.n_particles, int) and 1 <= self.n_particles <= 2000):
            raise ConfigError(f"FluidConfig.n_particles must be an integer in 1..2000, got {self.n_particles!r}")
        _positive("FluidConfig", full_ml=self.full_ml, radius_m=self.radius_m, density_kg_m3=self.density_kg_m3)
        if not (0.0 <= self.jitter_m < self.radius_m):
            raise ConfigError(f"FluidConfig.jitter_m must be in [0, radius_m), got {self.jitter_m!r}")

    @property
    def ml_per_particle(self) -> float:
        return self.full_ml / self.n_particles

    @property
    def particle_mass_kg(self) -> float:
        return self.density_kg_m3 * 4.0 / 3.0 * math.pi * self.radius_m**3

    def radii_m(self) -> np.ndarray:
        """(n_particles,) the spheres' radii, m."""
        u = np.random.default_rng(self.size_seed).uniform(-1.0, 1.0, self.n_particles)
        return self.radius_m * (1.0 + self.size_spread * u)

    @property
    def max_radius_m(self) -> float:
        return self.radius_m * (1.0 + self.size_spread)

    @property
    def packing_fraction(self) -> float:
        """Sphere volume over the bulk volume a particle stands for (random close packing ~0.64)."""
        return 4.0 / 3.0 * math.pi * self.radius_m**3 / (self.ml_per_particle * 1e-6)


@dataclass(frozen=True)
class GlassConfig:
    """A glass on a stand at a fixed pose, in metres.

    ``inner_radius_m`` / ``height_m``: inner cylinder (polygon inscribed radius) and wall height.
    ``offset_x_m``: glass axis distance from the q6 axis towards the pouring side (world +x).
    ``rim_below_axis_m``: the rim's distance below the q6 axis.
    """

    inner_radius_m: float = 0.05
    height_m: float = 0.10
    offset_x_m: float = 0.09
    rim_below_axis_m: float = 0.11
    wall_m: float = 0.004
    base_m: float = 0.02
    n_sides: int = 10
    friction: float = 0.6

    def __post_init__(self):
        if not (math.isfinite(self.friction) and self.friction >= 0):
            raise ConfigError(f"GlassConfig.friction must be >= 0, got {self.friction!r}")
        _positive("GlassConfig", inner_radius_m=self.inner_radius_m, height_m=self.height_m,
                  rim_below_axis_m=self.rim_below_axis_m, wall_m=self.wall_m, base_m=self.base_m)
        if not math.isfinite(self.offset_x_m):
            raise ConfigError(f"GlassConfig.offset_x_m must be finite, got {self.offset_x_m!r}")
        if not (isinstance(self.n_sides, int) and 6 <= self.n_sides <= 32):
            raise ConfigError(f"GlassConfig.n_sides must be an integer in 6..32, got {self.n_sides!r}")


@dataclass(frozen=True)
class SolverConfig:
    """MuJoCo options this scene sets on the world (see the module docstring)."""

    solver: str = "CG"
    iterations: int = 20
    tolerance: float = 1e-4
    sleep: bool = True
    midphase: bool = False

    def __post_init__(self):
        if self.solver not in ("CG", "PGS", "Newton"):
            raise ConfigError(f"SolverConfig.solver must be CG, PGS or Newton, got {self.solver!r}")
        if not (isinstance(self.iterations, int) and 1 <= self.iterations <= 1000):
            raise ConfigError(f"SolverConfig.iterations must be an integer in 1..1000, got {self.iterations!r}")
        _positive("SolverConfig", tolerance=self.tolerance)


@dataclass(frozen=True)
class PouringConfig:
    """The pouring scene.  ``drink_ml``: one drink (the paper: 100 ml)."""

    bottle: BottleConfig = field(default_factory=BottleConfig)
    fluid: FluidConfig = field(default_factory=FluidConfig)
    glass: GlassConfig = field(default_factory=GlassConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    drink_ml: float = 100.0
    settle_s: float = 0.6

    def __post_init__(self):
        for name, cls in (("bottle", BottleConfig), ("fluid", FluidConfig), ("glass", GlassConfig),
                          ("solver", SolverConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"PouringConfig.{name} must be a {cls.__name__}")
        _positive("PouringConfig", drink_ml=self.drink_ml)
        if not (0.0 <= self.settle_s <= 10.0):
            raise ConfigError(f"PouringConfig.settle_s must be in [0, 10] s, got {self.settle_s!r}")


@dataclass(frozen=True)
class Levels:
    """Where the fluid is, in ml (particle counts times ``FluidConfig.ml_per_particle``).

    ``fill_ml``: in the bottle; ``poured_ml``: in the glass; ``spilled_ml``: out of the bottle,
    below the glass rim and not in the glass; ``in_flight_ml``: out of the bottle above the rim.
    ``counts``: the same four as particle counts (fill, poured, spilled, in flight).
    """

    fill_ml: float
    poured_ml: float
    spilled_ml: float
    in_flight_ml: float
    counts: tuple


# -- geometry helpers (bottle frame / glass frame: z up along the axis) ----------------------

def _polygon_ring(body, inner_r, z0, z1, wall, n, **kw) -> None:
    """Side wall: ``n`` boxes whose inner faces form a regular polygon of inscribed radius
    ``inner_r``; each is widened by its wall thickness so the corners close."""
    half_w = (inner_r + wall) * math.tan(math.pi / n) + wall / 2
    for k in range(n):
        a = 2 * math.pi * k / n
        r = inner_r + wall / 2
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[wall / 2, half_w, (z1 - z0) / 2],
                      pos=[r * math.cos(a), r * math.sin(a), (z0 + z1) / 2],
                      quat=[math.cos(a / 2), 0, 0, math.sin(a / 2)], **kw)


def _polygon_cone(body, r0, r1, z0, z1, wall, n, **kw) -> None:
    """A conical ring (the shoulder): ``n`` plates whose inner faces run from inscribed radius
    ``r0`` at ``z0`` to ``r1`` at ``z1``; each as wide as the wider end, so neighbours overlap
    towards the narrow end (outside the opening)."""
    length = math.hypot(r0 - r1, z1 - z0)
    slope = np.array([r1 - r0, z1 - z0]) / length  # along the face, (radial, z)
    normal = np.array([slope[1], -slope[0]])  # outwards
    half_w = (max(r0, r1) + wall) * math.tan(math.pi / n) + wall / 2
    mid = np.array([(r0 + r1) / 2, (z0 + z1) / 2]) + normal * wall / 2
    for k in range(n):
        a = 2 * math.pi * k / n
        radial, tangent = np.array([math.cos(a), math.sin(a), 0.0]), np.array([-math.sin(a), math.cos(a), 0.0])
        ez = np.array([0.0, 0.0, 1.0])
        R = np.column_stack([normal[0] * radial + normal[1] * ez, tangent, slope[0] * radial + slope[1] * ez])
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, R.flatten())
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[wall / 2, half_w, length / 2],
                      pos=list(mid[0] * radial + mid[1] * ez), quat=list(quat), **kw)


def _geom_volume(g) -> float:
    return 8.0 * float(np.prod(g.size))  # boxes only


def _lattice(radius_at, z_floor, z_top, r, gap, n):
    """Up to ``n`` sphere centres (bottle frame) in hexagonal layers from ``z_floor`` up to
    ``z_top``, inside the inner radius ``radius_at(z)`` at the layer's top."""
    pitch = 2 * r + gap
    dz = pitch * math.sqrt(2.0 / 3.0)
    pts, layer, z = [], 0, z_floor + r + gap
    while len(pts) < n and z <= z_top - r:
        radius = radius_at(z + r)
        off = (pitch / 2, pitch / (2 * math.sqrt(3))) if layer % 2 else (0.0, 0.0)
        rows = int(2 * radius / (pitch * math.sqrt(3) / 2)) + 2
        for j in range(-rows, rows + 1):
            y = j * pitch * math.sqrt(3) / 2 + off[1]
            for i in range(-rows, rows + 1):
                x = i * pitch + (pitch / 2 if j % 2 else 0.0) + off[0]
                if math.hypot(x, y) <= radius - r - gap:
                    pts.append((x, y, z))
        layer += 1
        z += dz
    pts.sort(key=lambda p: (p[2], math.hypot(p[0], p[1])))
    return np.array(pts[:n]).reshape(-1, 3)


class PouringScene(PayloadBuilder):
    """Builds the bottle (payload), the fluid (free spheres), the glass and the parking tray,
    and measures where the fluid is.  Use it through :class:`PouringTask`."""

    name = "pouring"

    def __init__(self, config: PouringConfig | None = None):
        self.config = config or PouringConfig()
        if not isinstance(self.config, PouringConfig):
            raise ConfigError(f"config must be a PouringConfig, got {type(self.config).__name__}")
        self.next_fill_ml = self.config.fluid.full_ml
        self.radii = self.config.fluid.radii_m()
        self.p_world_glass = np.zeros(3)  # the glass's inner floor centre, set when built

    # -- building ------------------------------------------------------------------
    def add_to(self, ctx: BuildContext) -> None:
        c = self.config
        self._set_options(ctx.spec)
        axis_world = ctx.R_world_payload_home[:, 2]  # the tool axis = q6 axis
        up = np.array([0.0, 0.0, 1.0])
        if abs(axis_world @ up) > 1e-6:
            raise ConfigError("pouring needs the tool axis horizontal at the start pose (use pouring_world_config())")
        # Bottle frame: z up at the start pose, x along the tool axis away from the flange,
        # origin on the bottle axis at the height of the q6 axis.
        z_b = ctx.R_world_payload_home.T @ up
        x_b = np.array([0.0, 0.0, 1.0])
        self._R_pb = np.column_stack([x_b, np.cross(z_b, x_b), z_b])
        self._add_bottle(ctx.payload_body)
        pour_dir = np.cross(axis_world, up)  # where the mouth goes for q6 > 0
        p_axis = ctx.p_world_payload_home + axis_world * c.bottle.axis_offset_m  # on the bottle axis
        g = c.glass
        floor_z = p_axis[2] - g.rim_below_axis_m - g.height_m
        self.p_world_glass = np.array([*(p_axis[:2] + pour_dir[:2] * g.offset_x_m), floor_z])
        self.pour_dir_world = pour_dir
        self._add_glass(ctx.spec.worldbody)
        self._add_tray(ctx.spec.worldbody)
        self._add_particles(ctx.spec.worldbody)

    def _set_options(self, spec) -> None:
        s = self.config.solver
        spec.option.solver = getattr(mujoco.mjtSolver, f"mjSOL_{s.solver.upper()}")
        spec.option.iterations = s.iterations
        spec.option.tolerance = s.tolerance
        if s.sleep:
            spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        if not s.midphase:
            spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)

    def _add_bottle(self, payload_body) -> None:
        b = self.config.bottle
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self._R_pb.flatten())
        body = payload_body.add_body(name="bottle", pos=[0.0, 0.0, b.axis_offset_m], quat=list(quat))
        t, n = b.wall_m, b.n_sides
        z_floor = -b.floor_below_axis_m
        z_sh = z_floor + b.body_height_m
        look = dict(condim=1, rgba=[0.55, 0.75, 0.95, 0.35])
        geoms = []
        _polygon_ring(body, b.inner_radius_m, z_floor - b.floor_m, z_sh, t, n, **look)
        outer = (b.inner_radius_m + t) / math.cos(math.pi / n)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[outer, outer, b.floor_m / 2],
                      pos=[0, 0, z_floor - b.floor_m / 2], **look)
        z_neck = z_sh + b.shoulder_height_m
        _polygon_cone(body, b.inner_radius_m, b.neck_radius_m, z_sh, z_neck, t, n, **look)
        _polygon_ring(body, b.neck_radius_m, z_neck, z_neck + b.neck_height_m, t, n, **look)
        geoms = list(body.geoms)
        density = b.mass_kg / sum(_geom_volume(g) for g in geoms)
        for g in geoms:
            g.density = density
        self._z_floor, self._z_shoulder, self._z_neck = z_floor, z_sh, z_neck
        self._z_mouth = z_neck + b.neck_height_m

    def _add_glass(self, worldbody) -> None:
        g = self.config.glass
        body = worldbody.add_body(name="glass", pos=list(self.p_world_glass))
        look = dict(condim=3 if g.friction > 0 else 1, friction=[g.friction, 0.005, 0.0001], rgba=[0.9, 0.9, 0.95, 0.4])
        _polygon_ring(body, g.inner_radius_m, -g.base_m, g.height_m, g.wall_m, g.n_sides, **look)
        outer = (g.inner_radius_m + g.wall_m) / math.cos(math.pi / g.n_sides)
        # A thick base: MuJoCo's soft contacts let a pile landing at once sink a few mm, and
        # a thin floor lets it through.
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[outer, outer, g.base_m / 2],
                      pos=[0, 0, -g.base_m / 2], **look)
        stand = self.p_world_glass[2] - g.base_m
        if stand > 0.01:  # a post down to the floor, for pictures only
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.012, stand / 2, 0],
                          pos=[0, 0, -g.base_m - stand / 2], contype=0, conaffinity=0, density=0.0,
                          rgba=[0.5, 0.5, 0.5, 1])

    def _tray_grid(self) -> np.ndarray:
        f = self.config.fluid
        k = int(math.ceil(math.sqrt(f.n_particles)))
        pitch = 3.0 * f.max_radius_m
        ij = np.array([(i % k, i // k) for i in range(f.n_particles)], dtype=float)
        xy = self._tray_xy + (ij - (k - 1) / 2) * pitch
        return np.column_stack([xy, self._tray_top + self.radii])

    def _add_tray(self, worldbody) -> None:
        f = self.config.fluid
        k = int(math.ceil(math.sqrt(f.n_particles)))
        half = (k * 3.0 * f.max_radius_m) / 2 + 0.01
        self._tray_xy = np.array([-0.8, -0.8])  # behind the arm's base, out of its way
        self._tray_top = 0.01
        worldbody.add_geom(name="parking_tray", type=mujoco.mjtGeom.mjGEOM_BOX, size=[half, half, 0.005],
                           pos=[*self._tray_xy, 0.005], condim=3, friction=[0.8, 0.005, 0.0001],
                           rgba=[0.4, 0.35, 0.3, 1])

    def _add_particles(self, worldbody) -> None:
        f = self.config.fluid
        for i, p in enumerate(self._tray_grid()):
            body = worldbody.add_body(name=f"fluid{i}", pos=list(p))
            body.add_freejoint()
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[self.radii[i], 0, 0], mass=f.particle_mass_kg,
                          condim=1, rgba=[0.85, 0.65, 0.2, 1])

    def bind(self, world: World) -> None:
        m = world.model
        self.world = world
        self.bottle_body_id = m.body("bottle").id
        first = m.body("fluid0").id
        n = self.config.fluid.n_particles
        self._pbody = np.arange(first, first + n)
        self._qadr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self._pbody])
        self._vadr = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self._pbody])
        # Rolling resistance: friction on the glass, tray and floor sets spheres spinning and
        # nothing else would stop them (rolling persists, and a spinning sphere never sleeps).
        # Time constant 20 ms; explicit damping is stable while c dt / I << 2.
        f = self.config.fluid
        inertia = 0.4 * f.particle_mass_kg * self.radii**2
        m.dof_damping[self._vadr[:, None] + np.arange(3, 6)] = (inertia / 0.02)[:, None]
        self.active = np.zeros(n, dtype=bool)
        self._circ_bottle = 1.0 / math.cos(math.pi / self.config.bottle.n_sides)
        self._r2_glass = (self.config.glass.inner_radius_m / math.cos(math.pi / self.config.glass.n_sides)) ** 2
        self._rest_bottle = None
        self.removed_poured = 0
        self.removed_spilled = 0
        self.initial_count = 0

    # -- state ---------------------------------------------------------------------
    def count_for(self, fill_ml: float) -> int:
        f = self.config.fluid
        if not (math.isfinite(fill_ml) and 0.0 <= fill_ml <= f.full_ml + 1e-9):
            raise ConfigError(f"fill_ml must be in [0, {f.full_ml:g}] ml (a full bottle), got {fill_ml!r}")
        return int(round(fill_ml / f.ml_per_particle))

    def reset(self, world: World, rng: np.random.Generator) -> None:
        """Fill the bottle with ``next_fill_ml`` (seeded packing), park the rest, settle.

        A lattice is far looser than a settled packing in so narrow a bottle, so the bottle
        is filled in batches: a jittered lattice from the top of the settled heap up to the
        shoulder, 0.15 s to settle, again until every particle is in.
        """
        m, d = world.model, world.data
        f, b = self.config.fluid, self.config.bottle
        n = self.count_for(self.next_fill_ml)
        self._rest_bottle = None
        self.active[:] = False
        self.park(np.ones(f.n_particles, dtype=bool))
        placed, z_start = 0, self._z_floor
        gap = 0.3 * f.jitter_m + 1e-4
        while placed < n:
            pts = _lattice(self.inner_radius_at, z_start, self._z_neck, f.max_radius_m, gap, n - placed)
            if len(pts) == 0:
                raise ConfigError(f"{self.next_fill_ml:g} ml does not fit in the bottle ({placed} particles do)")
            pts[:, :2] += rng.uniform(-0.3, 0.3, (len(pts), 2)) * f.jitter_m
            R_wb, p_wb = d.xmat[self.bottle_body_id].reshape(3, 3), d.xpos[self.bottle_body_id]
            self._place(np.arange(placed, placed + len(pts)), p_wb + pts @ R_wb.T)
            placed += len(pts)
            self.active[:placed] = True
            self._run(0.15)
            z_start = float(self.bottle_coordinates()[:placed, 2].max()) + f.max_radius_m
        self.initial_count = n
        self.removed_poured = self.removed_spilled = 0
        self._run(self.config.settle_s)  # the world's servos hold q0 meanwhile
        d.time = 0.0
        d.qvel[:] = 0.0  # the world now finds the static equilibrium; follow() carries the fluid
        idx = np.flatnonzero(self.active)
        self._rest_bottle = (idx, self.bottle_coordinates()[idx].copy())

    def _run(self, seconds: float) -> None:
        m, d = self.world.model, self.world.data
        for _ in range(int(round(seconds / m.opt.timestep))):
            mujoco.mj_step(m, d)

    def _place(self, idx, pos_world) -> None:
        d = self.world.data
        for i, p in zip(idx, pos_world):
            a, v = self._qadr[i], self._vadr[i]
            d.qpos[a : a + 3] = p
            d.qpos[a + 3 : a + 7] = (1.0, 0.0, 0.0, 0.0)
            d.qvel[v : v + 6] = 0.0
        mujoco.mj_kinematics(self.world.model, d)

    def bottle_coordinates(self) -> np.ndarray:
        """(n, 3) particle centres in the bottle frame (z along its axis, 0 at the q6 axis), m."""
        d = self.world.data
        R_wb, p_wb = d.xmat[self.bottle_body_id].reshape(3, 3), d.xpos[self.bottle_body_id]
        return (d.xpos[self._pbody] - p_wb) @ R_wb

    def inner_radius_at(self, z):
        """Inscribed inner radius (m) of the bottle at height ``z`` of the bottle frame (body,
        then the cone of the shoulder, then the neck)."""
        b = self.config.bottle
        frac = np.clip((np.asarray(z) - self._z_shoulder) / b.shoulder_height_m, 0.0, 1.0)
        return b.inner_radius_m + (b.neck_radius_m - b.inner_radius_m) * frac

    def particle_positions(self) -> np.ndarray:
        """(n, 3) world positions of every particle, m."""
        return self.world.data.xpos[self._pbody]

    def classify(self):
        """Boolean masks (in_bottle, in_glass, spilled, in_flight) over the active particles.
        Radii are compared with the polygons' circumscribed circles (no particle centre can
        be between the polygon and that circle: walls are thicker than that gap)."""
        c = self.config
        xb = self.bottle_coordinates()
        z = xb[:, 2]
        r2 = xb[:, 0] ** 2 + xb[:, 1] ** 2
        r_lim = self.inner_radius_at(z) * self._circ_bottle  # body, cone, then the neck
        in_bottle = (z >= self._z_floor) & (z <= self._z_mouth) & (r2 <= r_lim * r_lim) & self.active
        xg = self.world.data.xpos[self._pbody] - self.p_world_glass
        below_rim = xg[:, 2] < c.glass.height_m
        in_glass = below_rim & (xg[:, 2] >= 0.0) & (xg[:, 0] ** 2 + xg[:, 1] ** 2 <= self._r2_glass)
        in_glass &= self.active & ~in_bottle
        out = self.active & ~in_bottle & ~in_glass
        return in_bottle, in_glass, out & below_rim, out & ~below_rim

    def levels(self) -> Levels:
        counts = tuple(int(np.count_nonzero(mask)) for mask in self.classify())
        v = self.config.fluid.ml_per_particle
        return Levels(*(k * v for k in counts), counts=counts)

    def view(self) -> "PouringView":
        in_bottle, in_glass, _, _ = self.classify()
        v = self.config.fluid.ml_per_particle
        d = self.world.data
        u0, u1, u2 = (float(x) for x in d.xmat[self.bottle_body_id][6:9])  # world up in bottle axes
        # The mouth's lowest point: its centre, then the neck radius down the mouth's plane.
        lip_z = float(d.xpos[self.bottle_body_id, 2]) + u2 * self._z_mouth - self.config.bottle.neck_radius_m * math.hypot(u0, u1)
        top = float((d.xpos[self._pbody[in_bottle], 2] + self.radii[in_bottle]).max()) if in_bottle.any() else -math.inf
        left = (self.initial_count - int(np.count_nonzero(in_bottle))) * v
        tilt = math.acos(max(-1.0, min(1.0, u2)))
        return PouringView(left - self.removed_ml, float(np.count_nonzero(in_glass)) * v, lip_z - top, tilt)

    @property
    def removed_ml(self) -> float:
        """Fluid taken out of play by :meth:`PouringTask.new_glass` since the reset."""
        return (self.removed_poured + self.removed_spilled) * self.config.fluid.ml_per_particle

    def park(self, mask) -> int:
        """Move the particles in ``mask`` to the tray at rest and out of play; returns how many."""
        idx = np.flatnonzero(mask)
        self._place(idx, self._tray_grid()[idx])
        self.active[idx] = False
        return len(idx)

    def mount_inertia_extra(self, world: World) -> float:
        """Inertia (kg m^2) of a full bottle's fluid about the mount hinge, lumped as if rigid
        at its initial packing (the hinge axis passes through the payload frame's origin)."""
        f, b = self.config.fluid, self.config.bottle
        pts = _lattice(self.inner_radius_at, self._z_floor, self._z_neck, f.max_radius_m, 1e-4, f.n_particles)
        p = np.array([0.0, 0.0, b.axis_offset_m]) + pts @ self._R_pb.T
        a = np.asarray(world.config.mount.axis_sensor, dtype=float)
        a = a / np.linalg.norm(a)
        d2 = np.sum(p * p, axis=1) - (p @ a) ** 2
        m = f.particle_mass_kg
        return float(m * d2.sum() + 0.4 * m * np.sum(self.radii[: len(p)] ** 2))

    def resting_loads(self, world: World) -> list:
        """The settled fluid's weight on the bottle: at rest the contacts pass on exactly the
        weight of the fluid at its centre of mass, so one load at the centre of mass."""
        on = self.active & (self.classify()[0])
        if not np.any(on):
            return []
        m = self.config.fluid.particle_mass_kg * int(np.count_nonzero(on))
        com = self.world.data.xpos[self._pbody[on]].mean(axis=0)
        return [(m * np.array(world.model.opt.gravity), com, self.bottle_body_id)]

    def follow(self, world: World) -> None:
        """Carry the settled fluid along when the world moves the bottle to its equilibrium."""
        if self._rest_bottle is None:
            return
        idx, xb = self._rest_bottle
        d = world.data
        R_wb, p_wb = d.xmat[self.bottle_body_id].reshape(3, 3), d.xpos[self.bottle_body_id]
        self._place(idx, p_wb + xb @ R_wb.T)

class PouringTask:
    """The pouring world and its fluid bookkeeping.

    ``PouringTask(world_config, config)`` builds the world with a :class:`PouringScene`.
    The compliant mount's ``frequency_hz`` holds with a *full* bottle: the fluid's inertia
    about the hinge (lumped at its initial packing) is added when the world tunes the hinge
    (``PayloadBuilder.mount_inertia_extra``).  The bracket's stiffness then stays fixed while
    the bottle empties, as a real one does: the mode rises and the static nod under the
    fluid's weight shrinks.

    Attributes: ``world`` (:class:`forcelfd.tasks.world.World`), ``scene``, ``config``.
    """

    def __init__(self, world_config: WorldConfig | None = None, config: PouringConfig | None = None):
        self.scene = PouringScene(config)
        self.config = self.scene.config
        self.world_config = world_config or pouring_world_config()
        self.world = build_world(self.world_config, self.scene)

    def reset(self, fill_ml: float | None = None, seed: int | None = 0, q0=None) -> None:
        """Arm at ``q0`` (default home), bottle filled with ``fill_ml`` (default full) in a
        packing drawn from ``seed``, settled for ``config.settle_s``; an empty glass."""
        self.scene.next_fill_ml = self.config.fluid.full_ml if fill_ml is None else float(fill_ml)
        self.scene.count_for(self.scene.next_fill_ml)  # validate before touching the world
        self.world.reset(q0, seed)

    def step(self, n: int = 1) -> None:
        self.world.step(n)

    def levels(self) -> Levels:
        return self.scene.levels()

    @property
    def fill_ml(self) -> float:
        return self.scene.levels().fill_ml

    @property
    def poured_ml(self) -> float:
        return self.scene.levels().poured_ml

    def new_glass(self) -> Levels:
        """Empty the glass and clean up the spill (a fresh glass for the next drink); the
        bottle keeps its fluid.  Returns the levels just before (what this drink poured)."""
        before = self.scene.levels()
        in_bottle, in_glass, spilled, in_flight = self.scene.classify()
        self.scene.removed_poured += int(np.count_nonzero(in_glass))
        self.scene.removed_spilled += int(np.count_nonzero(spilled))
        self.scene.park(in_glass | spilled)
        return before

    def view(self) -> "PouringView":
        """What a person watching the scene sees now (the teacher gets it delayed)."""
        return self.scene.view()


@dataclass(frozen=True, slots=True)
class PouringView:
    """What the teacher sees.

    ``left_ml``: fluid out of the bottle (in the glass, in the air or spilled); ``poured_ml``:
    in the glass; ``headroom_m``: height of the mouth's lowest lip point above the top of
    the fluid in the bottle (<= 0: the fluid reaches the lip); ``tilt_rad``: the bottle's
    tilt from upright.
    """

    left_ml: float
    poured_ml: float
    headroom_m: float
    tilt_rad: float
