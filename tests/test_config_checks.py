"""The finite-number check the configuration classes share (``forcelfd.errors.check_number``):
every class refuses the same bad values with one line naming the field, and takes any real
number in range, numpy's included."""

from __future__ import annotations

import math

import numpy as np
import pytest

from forcelfd.app.experiments import EvalConfig
from forcelfd.app.replay import ReplayConfig
from forcelfd.arbitration import ArbitrationConfig
from forcelfd.errors import ConfigError, check_number
from forcelfd.hdphmm import HDPConfig
from forcelfd.learners import SOGPLearnerConfig
from forcelfd.rendering import RenderConfig
from forcelfd.roger import RogerConfig
from forcelfd.safety import SafetyConfig
from forcelfd.sogp import SOGPConfig
from forcelfd.teleop import TeleopConfig

# (class, a field that must be > 0, a field that may be 0 or None)
CASES = [
    (TeleopConfig, "dt_s", None),
    (RenderConfig, "max_force_rate_n_s", "ramp_s"),
    (SafetyConfig, "max_force_n", None),
    (ReplayConfig, "give_up_s", None),
    (EvalConfig, "pouring_max_trial_s", None),
    (ArbitrationConfig, "cue_hz", "blend_s"),
    (SOGPLearnerConfig, "noise_ratio", None),
    (HDPConfig, "gamma", "kappa"),
    (RogerConfig, "psi0", None),
    (SOGPConfig, "signal_var", None),
]
BAD = [True, False, math.nan, math.inf, -math.inf, -1.0, "1", None]


@pytest.mark.parametrize("cls,strict,loose", CASES, ids=[c[0].__name__ for c in CASES])
def test_configs_refuse_the_same_bad_numbers(cls, strict, loose):
    for v in BAD + [0, 0.0]:
        with pytest.raises(ConfigError) as e:
            cls(**{strict: v})
        msg = str(e.value)
        assert strict in msg and "\n" not in msg and "finite number" in msg
    for v in (2, 2.5, np.float64(2.5), np.int64(2)):
        cls(**{strict: v})
    if loose:
        cls(**{loose: 0.0})
        cls(**{loose: np.float32(0.5)})
        for v in (True, math.nan, -0.5):
            with pytest.raises(ConfigError, match=loose):
                cls(**{loose: v})


def test_check_number_bounds_and_message():
    assert check_number(3, "x") == 3.0 and type(check_number(np.int32(3), "x")) is float
    assert check_number(0, "x", strict=False) == 0.0
    assert check_number(5.0, "x", minimum=5.0, strict=False) == 5.0
    with pytest.raises(ConfigError, match=r"^x must be a finite number > 5, got 5\.0$"):
        check_number(5.0, "x", minimum=5.0)
    with pytest.raises(ConfigError, match=r"^t must be a finite number of seconds > 0, got True$"):
        check_number(True, "t", unit="seconds")


def test_ur_arm_config_refuses_the_same_bad_numbers():
    """URArmConfig (the UR plug-in) has UR's ranges on top: the same bad values are refused
    with one line naming the field, before any range is compared (a string used to raise
    TypeError)."""
    from forcelfd.devices.ur_arm import URArmConfig

    optional = ("frequency_hz", "servo_time_s")
    fields = optional + ("lookahead_time_s", "gain", "velocity_limit_fraction", "position_margin_rad", "stale_after_s")
    for name in fields:
        for v in BAD:
            if v is None and name in optional:
                continue
            with pytest.raises(ConfigError) as e:
                URArmConfig(**{name: v})
            assert name in str(e.value) and "\n" not in str(e.value)
    URArmConfig(position_margin_rad=0.0, frequency_hz=np.float64(125.0), gain=np.int64(300))


def test_a_figure_goes_into_a_new_folder_and_a_bad_path_is_one_line(tmp_path):
    """``forcelfd.figures.figure`` (teach --figure, explore's and the reports' figures): a missing
    folder is made, as for a policy or a session; a folder that is a file is a ConfigError of one
    line (it was a traceback after the whole teaching session had run)."""
    from forcelfd.errors import ConfigError
    from forcelfd.figures import figure

    with figure(tmp_path / "new" / "f.png", (2.0, 2.0)) as ax:
        ax.plot([0, 1], [0, 1])
    assert (tmp_path / "new" / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="cannot write the figure") as err:
        with figure(tmp_path / "file" / "f.png", (2.0, 2.0)) as ax:
            ax.plot([0, 1], [0, 1])
    assert "\n" not in str(err.value)
