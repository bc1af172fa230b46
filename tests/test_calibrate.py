"""Payload identification through the real sensor path (forcelfd.calibrate, forcelfd identify).

The rig is the teaching world (MuJoCo ball-in-box, compliant mount), the sensor model, the
simulated NETCANOEM node on a python-can virtual bus, the ATI driver, SimArm and the loop's
simulated clock.  The truth is the rigid payload of a world built with the mount welded
(the same bodies at zero deflection) and the sensor model's configured offset.

What limits the accuracy (measured, docs/payload.md): the compliant mount's sag as the box
tilts (the box turns a little about the hinge, which a rigid model cannot follow: about
0.1-0.3 mm of centre of mass at 0.35 rad tilts), what is left of the mount's ringing after
averaging two periods, and the sensor noise (0.03-0.05 N, 1.5 mN m; gauge quantisation,
0.01 N and 1e-4 N m per count, is far below it).  Servo sag does not limit it: the measured
joint positions are used.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from forcelfd import cli
from forcelfd.calibrate import IdentifiedPayload, IdentifyConfig, identify_payload, tilt_poses
from forcelfd.clock import SimClock
from forcelfd.devices import ATIFTConfig, ATIFTDriver, serviced_ft
from forcelfd.errors import DeviceError
from forcelfd.ftcal import FTCalibration
from forcelfd.payload import Compensator, PayloadParams
from forcelfd.robot import load_arm
from forcelfd.app.teach import TeachConfig, TeachSession
from forcelfd.session import SessionReader
from forcelfd.tasks.ball_in_box import make_world
from forcelfd.tasks.ball_in_box_task import BallInBoxRunner
from forcelfd.tasks.sensor_model import SensorModel, SensorModelConfig
from forcelfd.tasks.world import SimArm
from forcelfd.teleop import TeleopConfig

G = 9.81
NOISE = np.array(SensorModelConfig().noise_std)
# The rig's sensor does not drift: its 2-3 mN/s would reach the noise's std in about ten
# seconds and hide what compensation leaves (the session tests keep the drift).
STILL = SensorModelConfig(drift_per_s=(0.0,) * 6)


class Rig:
    """The teaching world read through the CAN path on a simulated clock."""

    def __init__(self, seed: int, **node_kwargs):
        self.runner = BallInBoxRunner(TeleopConfig(), seed)
        self.world = self.runner.world
        self.sensor = SensorModel(config=replace(STILL, seed=seed))
        self.gauges = self.sensor.gauges(self.world.sample.wrench_sensor, 0)
        self.bus, self.node = serviced_ft(f"calib-{seed}-{id(self):x}", calibration=FTCalibration(),
                                          gauge_source=lambda: self.gauges, **node_kwargs)
        self.clock = SimClock()
        self.ft = ATIFTDriver(ATIFTConfig(bus="virtual:unused"), bus=self.bus, clock_ns=self.clock.now_ns)
        self.ft.connect()
        self.arm = SimArm(self.world)
        self.arm.connect()
        self.clock.add_stepper(self._step)

    def _step(self, t_ns: int) -> None:
        self.world.step()
        self.gauges = self.sensor.gauges(self.world.sample.wrench_sensor, t_ns)

    def hold(self, q, settle_s: float, read_s: float, move_s: float = 0.0):
        """Move to ``q`` (smoothly, in ``move_s``), hold it; (q, dq, wrench) of ``read_s`` of
        valid readings after ``settle_s``."""
        q0, n_move = self.arm.read().q, int(move_s * 1000)
        out = []
        for k in range(n_move + int((settle_s + read_s) * 1000)):
            s = min(1.0, (k + 1) / n_move) if n_move else 1.0
            self.clock.wait()
            a, f = self.arm.read(), self.ft.read()
            self.arm.command(q0 + (q - q0) * (3 * s**2 - 2 * s**3))
            if k >= n_move + settle_s * 1000 and f.ok:
                out.append((a.q, a.dq, f.wrench_sensor))
        return [np.array(x) for x in zip(*out)]

    def params(self):
        """The identified payload for the driver as it is tared now."""
        return self.identified.params_for(self.ft.calibration, self.ft.bias)

    def close(self):
        self.ft.disconnect()
        self.node.close()
        self.bus.shutdown()


def compensated(arm, params, Q, DQ, W):
    comp = Compensator(arm, params, "dynamic")
    return np.array([comp.external(q, dq, np.zeros(6), w) for q, dq, w in zip(Q, DQ, W)])


@pytest.fixture(scope="module")
def arm():
    return load_arm()


@pytest.fixture(scope="module")
def truth():
    world, _ = make_world(with_ball=False, compliant=False)
    return world.payload_params_true(), FTCalibration().gauges_to_wrench(SensorModelConfig().bias_gauges)


@pytest.fixture(scope="module")
def rig(arm):
    r = Rig(seed=3)
    r.runner.empty()
    r.identified = identify_payload(r.ft, r.arm, r.clock, arm, IdentifyConfig(), task="ball-in-box", seed=3)
    yield r
    r.close()


def test_identification_through_the_can_path_recovers_the_container(rig, truth):
    pi, bias = truth
    p = rig.identified.params
    s = rig.identified.summary
    print(f"mass error {1e3 * (p.mass_kg - pi[0]):+.3f} g, com error "
          f"{1e3 * np.linalg.norm(p.com_sensor_m - pi[1:4] / pi[0]):.3f} mm, cond {s['condition_number']:.2f}")
    assert p.mass_kg == pytest.approx(pi[0], rel=0.01)
    assert np.linalg.norm(p.com_sensor_m - pi[1:4] / pi[0]) < 2e-3
    # the offset: within the sensor noise (drift over the few seconds is 1e-2 N at most)
    assert np.all(np.abs(p.bias - bias) < np.r_[0.05, 0.05, 0.05, 0.003, 0.003, 0.003])
    # every sample crossed the bus: the driver's good readings are the windows' samples
    n_win = s["window_cycles"] * len(s["poses"])
    assert rig.ft.stats.good == n_win == rig.node.requests
    assert s["duration_s"] <= 5.0 and 1.0 < s["condition_number"] < 20.0
    # static mode: compensation with a point mass at the identified centre of mass
    assert np.allclose(p.inertia_com, 0.0, atol=1e-12) and s["physically_consistent"] is None


def test_stale_replies_make_a_pose_wait_for_enough_valid_samples(arm, truth):
    """A busy host (the F/T node's replies missing their deadline: 13 % of them, as a loaded
    machine's 233 of 267 in a window) does not fail the identification: a pose short of the
    valid samples it needs is held for another whole window, and the result is as good."""
    from forcelfd.devices import FaultInjector

    pi, _ = truth
    r = Rig(seed=4, faults=FaultInjector(seed=4, rates={"drop": 0.13}))
    try:
        r.runner.empty()
        ident = identify_payload(r.ft, r.arm, r.clock, arm, IdentifyConfig(), task="ball-in-box", seed=4)
        s, stale = ident.summary, r.ft.stats.stale
    finally:
        r.close()
    n_win, held = s["window_cycles"], s["windows_held"]
    assert len(held) == len(s["poses"]) and max(held) == 2 and set(held) <= {1, 2}
    # the stale replies were counted, and every pose had the valid samples it needed
    assert stale == r.node.faults.applied["drop"] and stale > 0.1 * n_win * sum(held)
    assert r.ft.stats.good + stale == n_win * sum(held)
    assert ident.params.mass_kg == pytest.approx(pi[0], rel=0.01)
    assert np.linalg.norm(ident.params.com_sensor_m - pi[1:4] / pi[0]) < 2e-3


def test_a_pose_that_stays_short_of_valid_samples_says_how_many_it_lacks(arm):
    from forcelfd.devices import FaultInjector

    r = Rig(seed=5, faults=FaultInjector(seed=5, rates={"drop": 0.6}))
    try:
        r.runner.empty()
        with pytest.raises(DeviceError, match=r"pose 0: \d+ valid F/T samples in 2 windows of 267 cycles, \d+ short of "
                                              r"the 241 needed \(flags: stale\); check the sensor status and the bus"):
            identify_payload(r.ft, r.arm, r.clock, arm, IdentifyConfig(max_windows=2))
    finally:
        r.close()


def test_the_empty_container_at_rest_compensates_to_the_sensor_noise(rig, arm):
    """Poses the identification did not use (other tilt directions, the home pose): the mean
    left is below the noise's std (the centre of mass error, 0.15 mm, is 0.9 mN m of torque
    here, 0.6 of the torque noise's std), the spread is the noise."""
    home = np.asarray(rig.world.config.q_home)
    poses = tilt_poses(arm, home, 0.3, 5)[[0, 2]]
    for q in poses:
        Q, DQ, W = rig.hold(q, 1.5, 0.4, move_s=1.5)  # slow, then the mount's ringing decays (0.5 s)
        ext = compensated(arm, rig.params(), Q, DQ, W)
        mean, rms = np.abs(ext.mean(axis=0)), np.sqrt(np.mean(ext**2, axis=0))
        print("mean / noise", np.round(mean / NOISE, 2), "rms / noise", np.round(rms / NOISE, 2))
        assert np.all(mean < NOISE)
        assert np.all(rms < 1.3 * NOISE)


def test_a_retare_is_converted_not_repeated(rig, arm):
    """Tare the driver somewhere else: the payload converted to the new host bias still
    compensates the container to the noise (the bias is kept relative to the tare)."""
    q = tilt_poses(arm, np.asarray(rig.world.config.q_home), 0.25, 3)[1]
    rig.hold(q, 1.5, 0.0, move_s=1.0)
    assert np.all(rig.ft.bias == 0)  # identified untared
    rig.ft.tare(200)
    Q, DQ, W = rig.hold(q, 0.0, 0.3)
    assert np.all(np.abs(compensated(arm, rig.params(), Q, DQ, W).mean(axis=0)) < NOISE)
    # without the conversion the container's own weight (tared away) is subtracted twice
    stale = compensated(arm, rig.identified.params, Q, DQ, W).mean(axis=0)
    assert np.linalg.norm(stale[:3]) > 0.9 * rig.identified.params.mass_kg * 9.81


def test_with_the_ball_inside_the_compensated_force_is_its_weight(rig, arm):
    ball_n = rig.runner.task.config.ball_mass_kg * G
    for start in (1, 4, 7, 9):
        rig.runner.task.set_start(start)
        rig.world.reset(seed=start)  # static equilibrium with the ball resting on the floor
        home = rig.world.sample.q.copy()
        Q, DQ, W = rig.hold(home, 0.0, 0.3)
        F = compensated(arm, rig.params(), Q, DQ, W)[:, :3].mean(axis=0)
        F_world = rig.world.sample.R_world_sensor @ F
        print(start, np.round(F_world, 4), f"{100 * (np.linalg.norm(F) / ball_n - 1):+.2f} %")
        assert np.linalg.norm(F) == pytest.approx(ball_n, rel=0.03)
        assert F_world[2] / np.linalg.norm(F) < -0.999  # straight down: the ball's weight


def test_dynamic_mode_adds_the_inertia(arm, truth):
    pi, _ = truth
    r = Rig(seed=4)
    try:
        r.runner.empty()
        ident = identify_payload(r.ft, r.arm, r.clock, arm, IdentifyConfig(mode="dynamic", n_poses=4))
    finally:
        r.close()
    p = ident.params
    true_I = PayloadParams(pi=pi).inertia_com
    rel = np.linalg.norm(p.inertia_com - true_I) / np.linalg.norm(true_I)
    print(f"dynamic: mass {1e3 * (p.mass_kg - pi[0]):+.2f} g, inertia {100 * rel:.1f} %")
    assert p.mass_kg == pytest.approx(pi[0], rel=0.01)
    assert np.linalg.norm(p.com_sensor_m - pi[1:4] / pi[0]) < 2e-3
    assert rel < 0.2 and ident.summary["motion_samples"] > 200 and ident.summary["physically_consistent"]


def test_the_pouring_bottle_is_identified_empty_and_clear_of_the_glass():
    """The session's own world: the bottle emptied, lifted clear of the glass (unlifted, two
    tilted poses pressed it onto the glass: 100 % errors), the fluid parked on its tray."""
    with TeachSession(TeachConfig(task="pouring", seed=2), out=None) as s:
        truth = s.identified.summary["truth"]
        noise = np.array(s.identified.summary["window_noise_rms"])
    print(f"pouring: mass {1e3 * truth['mass_error_kg']:+.2f} g, com {1e3 * truth['com_error_norm_m']:.2f} mm")
    assert abs(truth["mass_error_pct"]) < 1.0 and truth["com_error_norm_m"] < 2e-3
    assert truth["mass_kg"] == pytest.approx(0.238, abs=0.01)  # bottle (0.158 kg) and sensor plate, no beads
    # nothing touches: the windows hold the noise and a little ringing of the mount (its hinge
    # is about sensor x here: 2.4 times the noise on Tx, averaged out over whole periods)
    assert np.all(noise < 3 * NOISE)


# ------------------------------------------------------------------ the command and the session


def run_cli(argv, capsys):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def payload_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("payload") / "box.json"
    assert cli.main(["identify", "--task", "ball-in-box", "--sim", "--seed", "7", "--out", str(path)]) == 0
    return path


def test_identify_command_prints_the_error_against_the_true_payload(payload_file, truth, capsys, tmp_path):
    code, out, err = run_cli(["identify", "--seed", "7", "--out", str(tmp_path / "again.json"), "--json"], capsys)
    assert code == 0 and err == ""
    r = json.loads(out)
    pi, _ = truth
    assert r["mass_kg"] == pytest.approx(pi[0], rel=0.01)
    assert abs(r["truth"]["mass_error_pct"]) < 1.0 and r["truth"]["com_error_norm_m"] < 2e-3
    assert r["truth"]["mass_kg"] == pytest.approx(pi[0], abs=1e-9)
    # the same seed gives the same payload file, byte for byte
    assert (tmp_path / "again.json").read_bytes() == payload_file.read_bytes()


def test_teleop_identifies_first_and_keeps_it_in_the_session(payload_file, tmp_path):
    """The simulated default without --payload identifies (seeded: the file of the same
    seed) and stores the identification in the session's metadata."""
    path = tmp_path / "s.mcap"
    with TeachSession(TeachConfig(seed=7), out=path) as s:
        s.record(1, max_cycles=20)
    meta = SessionReader(path).metadata["payload"]
    saved = json.loads(payload_file.read_text())
    assert meta["source"] == "identified in simulation before teaching"
    assert meta["pi"] == saved["params"]["pi"] and meta["bias"] == saved["params"]["bias"]
    assert meta["identification"]["mode"] == "static" and meta["identification"]["seed"] == 7


def test_teleop_with_a_payload_file_uses_it(payload_file, tmp_path):
    path = tmp_path / "f.mcap"
    loaded = IdentifiedPayload.load(payload_file)
    with TeachSession(TeachConfig(seed=1, payload=str(payload_file)), out=path) as s:
        assert s.payload == loaded.params  # untared driver: the bias as identified
        s.record(1, max_cycles=10)
    assert SessionReader(path).metadata["payload"]["source"] == f"payload file {payload_file}"


def _bad_files(good: dict):
    def edit(**kw):
        d = json.loads(json.dumps(good))
        for k, v in kw.items():
            d[k] = v
        return json.dumps(d)

    nan = json.loads(json.dumps(good))
    nan["params"]["pi"][0] = float("nan")
    short = json.loads(json.dumps(good))
    short["params"]["bias"] = short["params"]["bias"][:5]
    neg = json.loads(json.dumps(good))
    neg["params"]["pi"][0] = -0.5
    pouring = json.loads(json.dumps(good))
    pouring["identification"]["task"] = "pouring"
    text = json.dumps(good)
    return {
        "truncated": (text[: len(text) // 2], "not valid JSON"),
        "not json": ("\x00\x01garbage", "not valid JSON"),
        "binary": (b"\xff\xfe\x00garbage", "not valid JSON"),
        "a policy": (json.dumps({"format": "forcelfd.policy", "version": 1}), "not a forcelfd payload file"),
        "version": (edit(version=99), "version 99 is not supported"),
        "nan": (json.dumps(nan, allow_nan=True), "field 'params.pi[0]' is nan: JSON has no NaN or Infinity"),
        "short bias": (json.dumps(short), "bias must be 6 finite numbers"),
        "negative mass": (json.dumps(neg), "mass must be >= 0"),
        "host bias": (edit(sensor={"serial": "FTSIM001", "host_bias_wrench": [0, 1]}), "host_bias_wrench must be 6"),
        "old gauges": (edit(version=1, sensor={"serial": "FTSIM001", "host_bias_gauges": [0, 1e6, 0, 0, 0, 0]}),
                       "host_bias_gauges must be 6 gauge readings"),
        "other task": (json.dumps(pouring), "identified for the pouring container, not ball-in-box"),
    }


def test_a_corrupt_or_wrong_payload_file_is_one_clear_line(payload_file, tmp_path, capsys):
    good = json.loads(payload_file.read_text())
    cases = _bad_files(good)
    cases["missing"] = (None, "cannot read the payload file")
    for name, (text, expect) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.json"
        if isinstance(text, bytes):
            path.write_bytes(text)
        elif text is not None:
            path.write_text(text)
        code, out, err = run_cli(["teleop", "--payload", str(path), "--out", str(tmp_path / "x.mcap")], capsys)
        assert code == 2, name
        assert err.count("\n") == 1 and "Traceback" not in err, (name, err)
        assert err.startswith("forcelfd teleop: error: ") and expect in err, (name, err)
        assert not (tmp_path / "x.mcap").exists()


def test_another_sensor_is_refused(payload_file):
    d = json.loads(payload_file.read_text())
    d["sensor"]["serial"] = "FT12345"
    with pytest.raises(Exception) as err:
        TeachSession(TeachConfig(seed=1, payload=IdentifiedPayload.from_dict(d, "payload X")))
    assert "identified with F/T sensor 'FT12345'" in str(err.value) and "identify again" in str(err.value)


def test_poses_that_do_not_excite_fail_through_the_cli_in_one_line(tmp_path, capsys):
    out_file = tmp_path / "flat.json"
    code, out, err = run_cli(["identify", "--poses", "3", "--tilt", "0", "--out", str(out_file)], capsys)
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("forcelfd identify: error: static identification is ill-posed: condition number")
    assert "use still poses with the sensor in several different orientations" in err
    assert not out_file.exists()


def test_bad_arguments_are_one_line(tmp_path, capsys):
    code, _, err = run_cli(["identify", "--poses", "0", "--out", str(tmp_path / "a.json")], capsys)
    assert code == 2 and "n_poses must be an integer in 1..50" in err and err.count("\n") == 1
    (tmp_path / "b.json").write_text("{}")
    code, _, err = run_cli(["identify", "--out", str(tmp_path / "b.json")], capsys)
    assert code == 2 and "exists; choose another name, or pass --overwrite" in err and err.count("\n") == 1

def test_a_hardware_sensor_needs_a_payload_file():
    """No identification in simulation for a sensor that is not on the simulated arm."""
    import can

    node_bus = can.Bus(interface="virtual", channel="calib-hw")
    from forcelfd.devices import SimFTNode

    node = SimFTNode(node_bus).start()  # stands in for hardware on a bus the session opens
    try:
        with pytest.raises(Exception, match="hardware F/T sensor needs its identified payload: .* --payload FILE"):
            TeachSession(TeachConfig(realtime=True, ft_bus="virtual:calib-hw"))
    finally:
        node.close()
