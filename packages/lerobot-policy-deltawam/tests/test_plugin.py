"""LeRobot finds the plugin by itself: its own discovery imports the distribution, `lerobot-train` trains a `deltawam`
policy, then fine-tunes it from `--policy.path`, and `lerobot-eval --policy.path` runs it on the built-in task
(`--env.type=deltawam_pickplace`) and in LeRobot's LIBERO env, with no `--policy.discover_packages_path` flag (each
run through LeRobot's console script, in a fresh process, as a user types it)."""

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
    # lerobot-eval on the built-in task, registered by the plugin as --env.type=deltawam_pickplace
    result = subprocess.run([str(BIN / "lerobot-eval"), f"--policy.path={second / 'pretrained_model'}",
                             "--policy.device=cpu", "--env.type=deltawam_pickplace", "--env.resolution=32",
                             "--env.episode_length=10", "--eval.n_episodes=2", "--eval.batch_size=2",
                             "--eval.use_async_envs=false", f"--output_dir={tmp_path / 'eval'}"],
                            capture_output=True, text=True, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads((tmp_path / "eval" / "eval_info.json").read_text())["overall"]["n_episodes"] == 2


@pytest.mark.slow
def test_public_libero_layout_trains_and_lerobot_eval_runs_it_in_libero(tmp_path):
    """A dataset in the public LIBERO layout (image / wrist_image, 8-d state, 10 fps) through `lerobot-train`, then
    one episode of LeRobot's own LIBERO env through `lerobot-eval --policy.path`, its initial states from
    `deltawam-envs lerobot-libero`."""
    import os

    from deltawam.data.synthetic import write_public_libero_layout

    root = write_public_libero_layout(tmp_path / "libero", episodes=2, length=24)
    data = ["--dataset.repo_id=local/libero", f"--dataset.root={root}"]
    common = ["--policy.type=deltawam", "--policy.preset=tiny", "--policy.device=cpu", "--policy.push_to_hub=false"]
    refused = subprocess.run([str(BIN / "lerobot-train"), *common, *data, f"--output_dir={tmp_path / 'no'}",
                              "--steps=1", "--wandb.enable=false"], capture_output=True, text=True)  # fmt: skip
    assert refused.returncode != 0 and "--policy.fps=10" in refused.stderr
    lerobot_train(*common, "--policy.fps=10", *data, f"--output_dir={tmp_path / 'run'}")
    ckpt = tmp_path / "run" / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt / "deltawam.json").read_text())["stride"] == 1  # 0.1 s at 10 fps

    env = {**os.environ, "LIBERO_CONFIG_PATH": str(tmp_path / "libero-config"), "MUJOCO_GL": "egl"}
    subprocess.run([str(BIN / "deltawam-envs"), "lerobot-libero", "--folder", env["LIBERO_CONFIG_PATH"]], env=env,
                   check=True, capture_output=True)  # fmt: skip
    result = subprocess.run([str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--policy.device=cpu",
                             "--env.type=libero", "--env.task=libero_spatial", "--env.task_ids=[0]",
                             "--env.episode_length=4", "--env.observation_height=256",
                             "--env.observation_width=256", "--eval.n_episodes=1", "--eval.batch_size=1",
                             "--eval.use_async_envs=false",
                             '--rename_map={"observation.images.image2": "observation.images.wrist_image"}',
                             f"--output_dir={tmp_path / 'eval'}"],
                            env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
