"""Replay's fast path against its reference: the scripted teacher's trials through the
compiled teleop step (``forcelfd._ikstep``, the default when built) and through the Python
step give the same trial to rounding.  Budget: about 5 s (two 2.5 s trials)."""

import numpy as np
import pytest

from forcelfd.app.replay import ControllerSpec, ReplayConfig, TrialSpec, identify_payload_file, run_trial
from forcelfd.errors import ConfigError
from forcelfd.session import SessionReader
from forcelfd.teleop import compiled_available

needs_compiled = pytest.mark.skipif(not compiled_available(), reason="forcelfd._ikstep is not built")


@needs_compiled
def test_teacher_trials_agree_to_rounding_with_the_compiled_step(tmp_path):
    payload = str(identify_payload_file(tmp_path / "payload.json"))
    got = {}
    for ik in ("python", "compiled"):
        out = tmp_path / f"{ik}.mcap"
        r = run_trial(TrialSpec(ControllerSpec("teacher"), 5, 3, ReplayConfig(max_trial_s=2.5, payload=payload, ik=ik),
                                out=str(out)))
        reader = SessionReader(out)
        assert reader.metadata["teleop"]["ik"] == ik  # the step that ran is recorded
        demo = reader.demos[0]
        got[ik] = r, demo.array("q_cmd"), demo.array("q"), demo.array("wrench_ext")
    (r_py, q_cmd_py, q_py, w_py), (r_c, q_cmd_c, q_c, w_c) = got["python"], got["compiled"]
    assert {k: r_py[k] for k in ("outcome", "time_s", "duration_s")} == {k: r_c[k] for k in ("outcome", "time_s",
                                                                                              "duration_s")}
    assert q_cmd_py.shape == q_cmd_c.shape and len(q_cmd_py) > 2000  # the teacher moved the arm all along
    assert np.ptp(q_cmd_py, axis=0).max() > 1e-3
    np.testing.assert_allclose(q_cmd_c, q_cmd_py, rtol=0, atol=1e-12)
    np.testing.assert_allclose(q_c, q_py, rtol=0, atol=1e-10)
    np.testing.assert_allclose(w_c, w_py, rtol=0, atol=1e-8)


def test_the_default_is_compiled_when_built_and_the_choice_is_checked():
    assert ReplayConfig().ik_step == ("compiled" if compiled_available() else "python")
    assert ReplayConfig(ik="python").ik_step == "python"
    with pytest.raises(ConfigError, match="unknown teleop step"):
        ReplayConfig(ik="fortran")


def test_the_linked_serviced_bus_gives_python_cans_virtual_bus_session(tmp_path):
    """The same frames in the same order: the sessions are equal record for record, bit for
    bit, and so are their metadata (a one-second demonstration, faults injected on the F/T
    node so that dropped, late and garbled frames cross the link too)."""
    from forcelfd.app.teach import TeachConfig, TeachSession

    payload = str(identify_payload_file(tmp_path / "payload.json"))
    rates = {"drop": 0.02, "late": 0.02, "wrong_dlc": 0.01, "unknown_id": 0.02, "error_frame": 0.005}
    got = {}
    for link in ("virtual", "linked"):
        out = tmp_path / f"{link}.mcap"
        with TeachSession(TeachConfig(seed=4, max_demo_s=1.0, payload=payload, ft_fault_rates=rates,
                                      serviced_link=link), out) as session:
            summary = session.record(1)
        reader = SessionReader(out)
        got[link] = summary, reader.metadata, reader.demos[0].records, reader.events
    (s_v, m_v, r_v, e_v), (s_l, m_l, r_l, e_l) = got["virtual"], got["linked"]
    assert {k: v for k, v in s_v.items() if k not in ("wall_s", "speed_x_realtime")} == \
        {k: v for k, v in s_l.items() if k not in ("wall_s", "speed_x_realtime")}
    assert m_v == m_l and len(r_v) == len(r_l) > 900
    assert r_v.tobytes() == r_l.tobytes()
    assert e_v == e_l and r_v["ft_stale"].any()  # the faults made stale samples, alike
    with pytest.raises(ConfigError, match="serviced_link must be one of"):
        TeachConfig(serviced_link="pigeon")


def test_a_linked_pair_delivers_copies_in_order_and_never_waits():
    import can

    from forcelfd.devices.bus import empty_check, frame, linked_pair

    host, node = linked_pair("t")
    waiting = empty_check(node)
    assert waiting is not None and not waiting() and node.recv(1.0) is None  # empty: at once, no wait
    sent = [frame(0x10 + i, bytes([i] * 8)) for i in range(3)]
    for f in sent:
        host.send(f)
    sent[0].data[0] = 99  # the receiver holds its own copy
    assert waiting()
    got = [node.recv(0) for _ in range(3)]
    assert [m.arbitration_id for m in got] == [0x10, 0x11, 0x12] and got[0].data[0] == 0
    assert all(m.is_rx and m.channel == "t" for m in got) and host.recv(0) is None  # no echo to the sender
    node.set_filters([{"can_id": 0x11, "can_mask": 0x7FF}])
    for f in sent:
        host.send(f)
    assert node.recv(0).arbitration_id == 0x11 and node.recv(0) is None
    node.shutdown()
    with pytest.raises(can.CanOperationError):
        host.send(sent[1])  # the peer is gone, as a send on a bus nobody listens to fails
    with pytest.raises(can.CanOperationError):
        node.recv(0)
    host.shutdown()
