"""The pouring world's granular physics against analytic and published truths.

Each test drives the real MuJoCo world (the arm's servos tilting the bottle through q6) or the
model's own functions, and compares with a truth computed independently: Beverloo's law, a
closed-form onset angle for a cylinder, Monte Carlo volumes of the bottle's interior, the
static weight of the contents.  Budget: about 70 s of simulated time (tasks/README.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from forcelfd.tasks.pouring import BottleConfig, PouringTask
from forcelfd.tasks.pouring_granular import S, BedGeometry, beads_move_out, beverloo_rate, surface_normal

G = 9.81


@pytest.fixture(scope="module")
def task():
    return PouringTask()


def _tilt_to(task, q6_rad: float, rate: float, hold_s: float = 0.0, on_step=None) -> None:
    """Servo q6 from where it is to ``q6_rad`` (relative to the start) at ``rate`` rad/s, then
    hold ``hold_s``; ``on_step()`` after every step."""
    w = task.world
    q = w.q_target.copy()
    q0 = np.array(w.config.q_home)
    target = q0[5] + q6_rad
    n = int(abs(target - q[5]) / rate * 1000) + int(hold_s * 1000)
    for _ in range(n):
        q[5] += math.copysign(min(rate * 1e-3, abs(target - q[5])), target - q[5])
        w.set_q_target(q)
        w.step()
        if on_step is not None:
            on_step()


class _MonteCarloBottle:
    """The bottle's interior as uniform random points (geometry frame: z from the floor)."""

    def __init__(self, bottle: BottleConfig, n: int = 2_000_000, seed: int = 0):
        prof = np.array(bottle.profile())
        rng = np.random.default_rng(seed)
        H, R = prof[-1, 0], prof[:, 1].max()
        z = rng.uniform(0.0, H, n)
        r = R * np.sqrt(rng.uniform(0.0, 1.0, n))
        phi = rng.uniform(0.0, 2 * math.pi, n)
        keep = r <= np.interp(z, prof[:, 0], prof[:, 1])
        self.p = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])[keep]
        self.dv = math.pi * R * R * H / n
        self.height, self.neck = H, prof[-1, 1]

    def below(self, psi: float, s: float) -> np.ndarray:
        return self.p[:, 0] * math.sin(psi) + self.p[:, 2] * math.cos(psi) <= s

    def onset_psi(self, volume_m3: float, kd: float) -> float:
        """The surface's tilt at which a bed of ``volume_m3`` reaches ``kd`` past the mouth's
        lowest rim point (bisection on the Monte Carlo volume below that plane)."""
        lo, hi = 0.0, math.pi
        for _ in range(40):
            psi = 0.5 * (lo + hi)
            s = (-self.neck + kd) * math.sin(psi) + self.height * math.cos(psi)
            if np.count_nonzero(self.below(psi, s)) * self.dv > volume_m3:
                lo = psi  # more than the bed fits under the plane: tilt further
            else:
                hi = psi
        return 0.5 * (lo + hi)

    def dead_volume(self, psi: float, kd: float) -> float:
        """What stays in a bottle held so its bed's surface is tilted ``psi``: the bed whose
        surface sits ``kd`` past the lowest rim point."""
        s = (-self.neck + kd) * math.sin(psi) + self.height * math.cos(psi)
        return np.count_nonzero(self.below(psi, s)) * self.dv

    def centre(self, n, volume_m3: float) -> np.ndarray:
        """Centre of mass of the bed of ``volume_m3`` under a surface of normal ``n``."""
        h = self.p @ np.asarray(n)
        s = np.sort(h)[int(round(volume_m3 / self.dv))]
        return self.p[h <= s].mean(axis=0)


@pytest.fixture(scope="module")
def mc(task):
    return _MonteCarloBottle(task.config.bottle)


def test_a_covered_mouth_discharges_at_beverloos_rate_whatever_the_fill(task):
    """Beverloo et al. 1961: W = C rho_b sqrt(g) (D - k d)^(5/2), independent of the height of
    material above the orifice.  The bottle held upside down empties at that constant rate,
    and the wrist sees its weight fall at W g (plus the jet's steady reaction)."""
    f, b = task.config.fluid, task.config.bottle
    D = 2 * b.neck_radius_m
    q_beverloo = f.beverloo_c * math.sqrt(G) * (D - f.beverloo_k * f.bead_diameter_m) ** 2.5
    assert beverloo_rate(D, b.neck_radius_m, f.bead_diameter_m, f.beverloo_c, f.beverloo_k, G)[0] == \
        pytest.approx(q_beverloo, rel=1e-12)
    assert q_beverloo * 1e6 == pytest.approx(107.2, abs=0.1)  # ml/s for 1 mm beads in a 21.74 mm bore
    task.reset(900.0)
    rigid_kg = task.world.payload_params_true()[0]
    _tilt_to(task, 3.0, 2.0, hold_s=0.5)  # 172 degrees: the neck points straight down
    t, vol, fz, flow = [], [], [], []

    def record():
        s = task.world.sample
        R = s.R_world_sensor
        t.append(s.t_ns * 1e-9)
        vol.append(task.scene.volume_m3)
        fz.append((R @ s.wrench_sensor[:3])[2])
        flow.append(task.scene.flow_m3_s)

    _tilt_to(task, 3.0, 1.0, hold_s=3.0, on_step=record)
    t, vol, fz, flow = map(np.array, (t, vol, fz, flow))
    assert vol[-1] > 400e-6  # still covered: the whole window is the steady discharge
    assert np.all(flow == pytest.approx(q_beverloo, rel=1e-9))  # constant, whatever the fill
    rate = -np.polyfit(t, vol, 1)[0]
    assert rate == pytest.approx(q_beverloo, rel=1e-3)
    # The sensor: the weight falls at rho_b Q g; the jet pushes back with rho_b Q v.
    rho_b = f.bulk_density_kg_m3
    assert np.polyfit(t, fz, 1)[0] == pytest.approx(rho_b * q_beverloo * G, rel=5e-3)
    a = math.pi * (b.neck_radius_m - 0.5 * f.beverloo_k * f.bead_diameter_m) ** 2
    thrust = rho_b * q_beverloo * (q_beverloo / a)  # N, up: the jet points down
    weight = (rigid_kg + rho_b * vol) * G
    assert np.mean(fz + weight) == pytest.approx(thrust, rel=0.05)  # 53 mN; the mount still rings a little


def test_a_thin_opening_discharges_as_a_slot():
    """The covered sliver of the mouth is a slot of width h and length L ~ sqrt(h): Beverloo's
    law for slots, W ~ L h^(3/2), makes the rate grow as (h - k d)^2 near the onset."""
    R, d, C, k = 0.01087, 1e-3, 0.58, 1.4
    h = np.array([0.2, 0.4, 0.8]) * 1e-3
    q = np.array([beverloo_rate(k * d + x, R, d, C, k, G)[0] for x in h])
    slopes = np.diff(np.log(q)) / np.diff(np.log(h))
    assert np.all(slopes == pytest.approx(2.0, abs=0.03))
    assert beverloo_rate(k * d, R, d, C, k, G)[0] == 0.0  # no bead centre fits: nothing flows


def _forward(theta: float, slope: float):
    """(up, surface normal) in the bottle frame, tilted ``theta`` in its x-z plane, the surface
    avalanched to ``slope``."""
    up = (math.sin(theta), 0.0, math.cos(theta))
    psi = max(theta - slope, 0.0)
    return up, (math.sin(psi), 0.0, math.cos(psi))


@pytest.mark.parametrize("fill_ml", [100.0, 300.0, 500.0, 700.0, 900.0])
def test_flow_rises_monotonically_with_tilt_past_the_onset(task, fill_ml):
    """At a fixed fill, the discharge is nil up to the onset and then grows with the tilt, up to
    Beverloo's rate for the whole mouth."""
    f = task.config.fluid
    theta = np.radians(np.arange(0.0, 180.01, 0.5))
    q = []
    for th in theta:
        up, n = _forward(th, f.max_slope_rad)
        q.append(task.scene.discharge(n, fill_ml * 1e-6)[0] if beads_move_out(n, up, f.repose_rad) else 0.0)
    q = np.array(q)
    on = np.flatnonzero(q > 0)
    assert len(on) and np.all(q[on[0]:] > 0)  # once it flows, it flows at every larger tilt
    assert np.all(np.diff(q) >= -1e-12 * q.max())
    D = 2 * task.config.bottle.neck_radius_m
    assert q[-1] == pytest.approx(f.beverloo_c * math.sqrt(G) * (D - f.beverloo_k * f.bead_diameter_m) ** 2.5)


def test_the_onset_in_a_cylinder_is_where_the_tilted_surface_reaches_the_rim():
    """A cylinder of radius R and height H holding a bed h0 deep: a plane tilted psi keeps the
    volume while it cuts the wall only, so its surface reaches k d past the rim at
    tan(psi) = (H - h0) / (R - k d); the table finds the same tilt."""
    R, H, kd = 0.04, 0.2, 1.4e-3
    geo = BedGeometry(((0.0, R), (H, R)))
    for h0 in (0.12, 0.15, 0.18):
        v = math.pi * R * R * h0
        truth = math.atan((H - h0) / (R - kd))
        assert h0 - R * math.tan(truth) > 0  # the plane stays off the floor: the formula holds
        lo, hi = 0.0, math.pi / 2
        for _ in range(40):
            psi = 0.5 * (lo + hi)
            depth = geo.mouth_depth(psi, geo.lookup(psi, v)[S])
            lo, hi = (lo, psi) if depth > kd else (psi, hi)
        assert psi == pytest.approx(truth, abs=math.radians(0.1))


@pytest.mark.parametrize("fill_ml", [200.0, 500.0, 800.0])
def test_the_onset_tilt_is_the_fill_geometry_plus_the_angle_of_stability(task, mc, fill_ml):
    """Tilting the real bottle slowly, the first beads leave when the bed's surface, at the
    beads' maximum angle of stability, reaches k d past the lip: the tilt where the bottle's
    interior (Monte Carlo) holds the fill under that plane, plus that angle."""
    f = task.config.fluid
    kd = f.beverloo_k * f.bead_diameter_m
    truth = mc.onset_psi(fill_ml * 1e-6, kd) + f.max_slope_rad
    task.reset(fill_ml)
    _tilt_to(task, truth - 0.15, 1.0)
    seen = []

    def watch():
        if task.scene.flow_m3_s > 0 and not seen:
            seen.append(task.view().tilt_rad)

    _tilt_to(task, truth + 0.1, 0.05, on_step=watch)
    assert seen and seen[0] == pytest.approx(truth, abs=math.radians(0.1))


def test_repeated_pours_never_stall_and_drain_to_what_the_lip_holds_back(task, mc):
    """No clogging: tilted further and further, drink after drink, the beads flow at every step
    while the bed is past the lip, and each hold drains towards what the geometry leaves below
    the lip at that tilt (Monte Carlo), never below it.  Every step the beads are all
    somewhere: bottle, glass, spill, stream, and the glasses emptied (mass conservation)."""
    f = task.config.fluid
    kd = f.beverloo_k * f.bead_diameter_m
    task.reset(800.0)
    scene = task.scene
    gaps = []

    def check():
        lv = task.levels()
        total = lv.fill_ml + lv.poured_ml + lv.spilled_ml + lv.in_flight_ml + scene.removed_ml
        assert total == pytest.approx(800.0, abs=1e-9)
        psi, row = scene.bed_now()
        r = scene._xmat.tolist()
        past_lip = scene.geometry.mouth_depth(psi, row[S]) > kd + 1e-4
        if past_lip and beads_move_out(scene.n_bottle, (r[6], r[7], r[8]), f.repose_rad) and scene.flow_m3_s == 0:
            gaps.append(task.world.t_ns)

    fills = []
    for theta in (1.85, 2.05, 2.25, 2.45):
        _tilt_to(task, theta, 1.0, hold_s=1.0, on_step=check)
        dead = mc.dead_volume(task.view().tilt_rad - f.max_slope_rad, kd) * 1e6
        excess_1s = task.fill_ml - dead
        _tilt_to(task, theta, 1.0, hold_s=5.0, on_step=check)
        excess = task.fill_ml - dead
        assert -1.0 < excess < 0.5 * excess_1s, f"held at {theta} rad: {excess:.1f} ml above the lip's hold"
        fills.append(task.fill_ml)
        _tilt_to(task, 0.0, 2.0, hold_s=0.5, on_step=check)
        task.new_glass()
    assert gaps == [] and np.all(np.diff(fills) < 0) and fills[-1] < 100.0


def test_the_granular_surface_turns_with_the_bottle_until_it_avalanches():
    """The surface keeps its place in the bottle within the maximum angle of stability of
    world up, and is carried at exactly that slope beyond it (a play operator)."""
    rng = np.random.default_rng(1)
    slope = math.radians(22.9)
    n = (0.0, 0.0, 1.0)
    theta = np.cumsum(rng.normal(0, 0.05, 400))  # a random walk of the tilt, both ways
    for th, az in zip(theta, np.cumsum(rng.normal(0, 0.02, 400))):
        up = (math.sin(th) * math.cos(az), math.sin(th) * math.sin(az), math.cos(th))
        m, ang = surface_normal(n, up, slope)
        assert ang <= slope + 1e-12 and math.isclose(math.hypot(*m), 1.0, rel_tol=1e-12)
        before = math.acos(min(1.0, np.dot(n, up)))
        if before <= slope:
            assert m is n  # within the band: the bed does not move
        else:
            assert ang == pytest.approx(slope, abs=1e-12)
            # it turned towards up in the plane of the two: n, m and up are coplanar
            assert abs(np.dot(np.cross(n, up), m)) < 1e-9
        n = m


def _expected_wrench(task, com_bottle, mass_kg):
    """(6,) the static wrench in the sensor frame of the rigid container plus a point mass
    ``mass_kg`` at ``com_bottle`` (bottle frame)."""
    import pinocchio as pin

    w = task.world
    d = w.data
    R_ws = d.site_xmat[w.site_id].reshape(3, 3)
    p_ws = d.site_xpos[w.site_id]
    b = task.scene.bottle_body_id
    p_com = d.xpos[b] + d.xmat[b].reshape(3, 3) @ com_bottle
    rigid = pin.Inertia.FromDynamicParameters(w.payload_params_true())
    bed = pin.Inertia(mass_kg, R_ws.T @ (p_com - p_ws), np.zeros((3, 3)))
    total = rigid + bed
    g_s = R_ws.T @ np.array([0.0, 0.0, -G])
    f = total.mass * g_s
    return np.r_[f, np.cross(total.lever, f)]


def _static_sensor(task, n=400):
    acc = np.zeros(6)
    for _ in range(n):
        task.step()
        acc += task.world.sample.wrench_sensor
    return acc / n


@pytest.mark.parametrize("fill_ml", [0.0, 250.0, 500.0, 1000.0])
def test_the_sensor_feels_the_contents_weight_at_rest_upright(task, fill_ml):
    """At rest the wrist's wrench is the weight of the container plus the beads, the beads'
    acting at the centre of an upright bed (exact: frusta of the bottle's profile)."""
    task.reset(fill_ml)
    geo = task.scene.geometry
    v = fill_ml * 1e-6
    # the bed's height h and its centre from the profile's frusta (numerically, independent of the table)
    lo, hi = 0.0, geo.height_m
    for _ in range(60):
        h = 0.5 * (lo + hi)
        lo, hi = (h, hi) if geo.volume_below_height(h) < v else (lo, h)
    z = np.linspace(0.0, h, 20001)
    a = math.pi * np.asarray(geo.radius_at(z)) ** 2
    zc = np.trapezoid(a * z, z) / np.trapezoid(a, z) if v > 0 else 0.0
    com = np.array([0.0, 0.0, zc - task.config.bottle.floor_below_axis_m])
    want = _expected_wrench(task, com, task.config.fluid.bulk_density_kg_m3 * v)
    got = _static_sensor(task)
    np.testing.assert_allclose(got, want, atol=1e-6)  # N, N m: the table's bed against the frusta


def test_the_sensor_feels_the_contents_weight_at_rest_tilted(task, mc):
    """Tilted 60 degrees (beyond the angle of stability: the bed has avalanched, still inside)
    and held still, the wrench is the weight at the tilted bed's centre (Monte Carlo)."""
    task.reset(500.0)
    _tilt_to(task, 1.05, 0.5, hold_s=3.0)
    assert task.levels().in_flight_ml == 0.0 and task.fill_ml == 500.0
    n = np.array(task.scene.n_bottle)
    com = mc.centre(n, 500e-6) + np.array([0.0, 0.0, -task.config.bottle.floor_below_axis_m])
    want = _expected_wrench(task, com, task.config.fluid.bulk_density_kg_m3 * 500e-6)
    got = _static_sensor(task, 134)  # one period of the mount mode
    np.testing.assert_allclose(got[:3], want[:3], atol=1e-4)  # N: what the mount still rings
    np.testing.assert_allclose(got[3:], want[3:], atol=2e-4)  # N m: 0.03 mm of the bed's centre


def test_in_base_axes_tx_follows_fz_through_a_lever_no_tilt_changes(task):
    """Why MIFS-U does not take Tx for pouring (the paper's {Tx, Fz}): q6 tilts the bottle about
    the tool axis, world y, so the contents' lever along y (the bottle axis's offset from the
    sensor) never changes and, at rest, the torque about world x moves with Fz through that
    lever (r x F with F along z): Tx carries nothing Fz does not. On the recorded
    demonstrations Tx = 0.080 Fz + c (correlation 0.999, docs/results.md)."""
    w = task.world

    def base_wrench(fill_ml, q6=0.0):
        task.reset(fill_ml)
        if q6:
            _tilt_to(task, q6, 0.5, hold_s=2.0)
        s = _static_sensor(task, 134)  # one period of the mount mode
        R = w.data.site_xmat[w.site_id].reshape(3, 3)  # R_world_sensor
        return R @ s[:3], R @ s[3:]

    f0, t0 = base_wrench(0.0)
    lever = w.data.xpos[task.scene.bottle_body_id][1] - w.data.site_xpos[w.site_id][1]  # m, along world y
    for fill_ml, q6 in ((250.0, 0.0), (1000.0, 0.0), (500.0, 0.6), (1000.0, 0.3)):
        f, t = base_wrench(fill_ml, q6)
        assert np.all(np.abs(f[:2]) < 0.02 * abs(f[2]))  # the weight is vertical
        assert (t[0] - t0[0]) / (f[2] - f0[2]) == pytest.approx(lever, abs=2e-3)
