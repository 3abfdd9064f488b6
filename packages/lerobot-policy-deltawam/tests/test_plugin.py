"""LeRobot finds the plugin by itself: its own discovery imports the distribution, and `lerobot-train` trains a
`deltawam` policy, then fine-tunes it from `--policy.path`, with no `--policy.discover_packages_path` flag (each run
through LeRobot's console script, in a fresh process, as a user types it)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from deltawam.data.synthetic import write_synthetic_dataset

BIN = Path(sys.executable).parent

DISCOVER = """
import sys
from lerobot.configs import PreTrainedConfig
from lerobot.utils.import_utils import register_third_party_plugins
before = "deltawam" in PreTrainedConfig.get_known_choices()
register_third_party_plugins()
print(before, "lerobot_policy_deltawam" in sys.modules, PreTrainedConfig.get_choice_class("deltawam").__name__)
"""


def test_lerobots_discovery_imports_the_plugin_and_registers_deltawam():
    out = subprocess.run([sys.executable, "-c", DISCOVER], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "True", "DeltaWAMConfig"]


def lerobot_train(*args: str) -> None:
    result = subprocess.run([str(BIN / "lerobot-train"), *args, "--steps=1", "--batch_size=2", "--num_workers=0",
                             "--save_freq=1", "--log_freq=1", "--wandb.enable=false"],
                            capture_output=True, text=True, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]


@pytest.mark.slow
def test_lerobot_train_then_fine_tune_from_the_policy_path_with_no_flag(tmp_path):
    root = write_synthetic_dataset(tmp_path / "synthetic", episodes=2, length=30, resolution=32)
    data = ["--dataset.repo_id=local/synthetic", f"--dataset.root={root}"]
    lerobot_train("--policy.type=deltawam", "--policy.preset=tiny", "--policy.device=cpu",
                  "--policy.push_to_hub=false", *data, f"--output_dir={tmp_path / 'first'}")  # fmt: skip
    first = tmp_path / "first" / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((first / "config.json").read_text())["type"] == "deltawam"
    lerobot_train(f"--policy.path={first}", "--policy.push_to_hub=false", *data, f"--output_dir={tmp_path / 'second'}")
    second = tmp_path / "second" / "checkpoints" / "last"
    assert json.loads((second / "training_state" / "training_step.json").read_text())["step"] == 1
    assert json.loads((second / "pretrained_model" / "config.json").read_text())["type"] == "deltawam"
