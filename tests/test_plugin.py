"""The installed distribution is discovered by LeRobot with no extra flag."""

import importlib.metadata
import subprocess
import sys
from pathlib import Path

from subprocess_limits import FRESH_PYTHON_TIMEOUT_S

BIN = Path(sys.executable).parent


def test_distribution_name_uses_underscores():
    assert importlib.metadata.distribution("lerobot_policy_evoscene").metadata["Name"] == "lerobot_policy_evoscene"


def test_discovery_from_clean_subprocess():
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "register_third_party_plugins()\n"
        "from lerobot.policies.factory import get_policy_class\n"
        "from lerobot.configs.policies import PreTrainedConfig\n"
        "cls = get_policy_class('evoscene')\n"
        "print(cls.__module__, cls.__name__, PreTrainedConfig.get_choice_class('evoscene').__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=FRESH_PYTHON_TIMEOUT_S)
    assert out.returncode == 0, out.stderr
    assert "lerobot_evoscene.modeling_evoscene EvoScenePolicy EvoSceneConfig" in out.stdout


def test_plugin_import_stays_light():
    code = (
        "import sys, lerobot_policy_evoscene\n"
        "heavy = [m for m in ('mujoco', 'gymnasium_robotics', 'lerobot_evoscene.modeling_evoscene', "
        "'lerobot_evoscene.supervision.hooks') if m in sys.modules]\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=FRESH_PYTHON_TIMEOUT_S)
    assert out.returncode == 0, out.stderr
    assert "HEAVY []" in out.stdout


def test_lerobot_train_help_lists_evoscene_options():
    out = subprocess.run([str(BIN / "lerobot-train"), "--help"], capture_output=True, text=True,
                         timeout=FRESH_PYTHON_TIMEOUT_S)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "evoscene" in out.stdout.split("--policy.type {", 1)[1].split("}", 1)[0]
    out = subprocess.run([str(BIN / "lerobot-train"), "--policy.type=evoscene", "--help"],
                         capture_output=True, text=True, timeout=FRESH_PYTHON_TIMEOUT_S)
    assert out.returncode == 0, out.stderr[-2000:]
    for option in ("--policy.n_prior_slots", "--policy.n_obs_slots", "--policy.key_frame_offsets",
                   "--policy.prior_mode", "--policy.loss_hooks"):
        assert option in out.stdout, option
