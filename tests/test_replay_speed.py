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
