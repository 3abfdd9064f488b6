"""The LeRobot plugin through LeRobot's own factory: config registered as `deltawam`, policy and processors found by
naming convention, a training step on a generated dataset loaded with LeRobot's delta timestamps, select_action with
queues that reset() clears, and save/load."""

import dataclasses
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from deltawam.data.synthetic import write_synthetic_dataset
from deltawam.evaluate import checkpoint_identity
from deltawam.lerobot import DeltaWAMConfig, DeltaWAMPolicy
from deltawam.modeling_deltawam import DeltaWAM
from deltawam.online import OnlinePolicy
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors
from safetensors.torch import load_file


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = write_synthetic_dataset(tmp_path_factory.mktemp("lerobot") / "synthetic", episodes=2, length=40,
                                   resolution=32)  # fmt: skip
    return root, LeRobotDatasetMetadata("local/synthetic", root=root)


def tiny_config(**kw) -> DeltaWAMConfig:
    return DeltaWAMConfig(preset="tiny", device="cpu", push_to_hub=False, **kw)


def test_registered_under_lerobot_naming():
    assert PreTrainedConfig.get_choice_class("deltawam") is DeltaWAMConfig
    assert get_policy_class("deltawam") is DeltaWAMPolicy
    config = tiny_config()
    assert config.observation_delta_indices == [-6, -4, -2, 0, 2, 4, 6, 8, 10, 12]
    assert config.action_delta_indices == list(range(-8, 16))
    assert config.wam_config().horizon == 16 and config.wam_config().resolution == 64
    assert tiny_config(chunk_size=8, n_action_steps=4).action_delta_indices == list(range(-8, 8))
    assert tiny_config(futures=8).wam_config().futures == 8 and tiny_config().wam_config().futures == 1
    with pytest.raises(ValueError, match="preset"):
        DeltaWAMConfig(preset="huge")


def test_train_step_and_select_action_through_lerobot_factory(dataset, tmp_path):
    root, meta = dataset
    config = tiny_config()
    policy = make_policy(config, ds_meta=meta)
    assert isinstance(policy, DeltaWAMPolicy)
    assert policy.model.config.cameras == ("agentview", "eye_in_hand") and policy.model.config.state_dim == 9
    # the statistics come from the dataset and live in LeRobot's processors only: the model inside sees normalised
    # values (its own normaliser is the identity)
    assert not policy.model.normalizer.has_stats
    pre, post = make_pre_post_processors(config, dataset_stats=meta.stats)
    lo, hi = (torch.as_tensor(meta.stats["action"][k]).float() for k in ("min", "max"))
    varies = hi > lo
    scaled = pre({"observation.state": torch.zeros(1, 9), "action": hi[None]})["action"][0]
    assert varies.sum() >= 3 and torch.allclose(scaled[varies], torch.ones(int(varies.sum())))  # max -> 1

    # LeRobot's own delta timestamps: every observation.* key at the frame offsets (pitfall 5), actions -8..15
    data = LeRobotDataset("local/synthetic", root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
    loader = torch.utils.data.DataLoader(data, batch_size=3, shuffle=True, generator=torch.Generator().manual_seed(0))
    batch = pre(next(iter(loader)))
    assert batch["observation.state"].shape == (3, 10, 9) and batch["action"].shape == (3, 24, 7)

    policy.train()
    optimizer = config.get_optimizer_preset().build(policy.get_optim_params())
    frozen = {k: v.clone() for k, v in policy.model.backbone.state_dict().items()}
    before = {k: v.clone() for k, v in policy.model.dit.state_dict().items()}
    loss, metrics = policy.forward(batch)
    assert loss.dim() == 0 and torch.isfinite(loss) and "flow_loss" in metrics
    loss.backward()
    optimizer.step()
    assert any(not torch.equal(before[k], v) for k, v in policy.model.dit.state_dict().items())
    assert all(torch.equal(frozen[k], v) for k, v in policy.model.backbone.state_dict().items())
    torch.manual_seed(1)
    mean, _ = policy.forward(batch)
    torch.manual_seed(1)
    per_sample, _ = policy.forward(batch, reduction="none")  # one batched pass, a loss per sample
    assert per_sample.shape == (3,) and torch.isfinite(per_sample).all()
    torch.testing.assert_close(per_sample.mean(), mean)
    # a query mid-training (select_action between steps) leaves every module's training flag as it was
    flags = {name: m.training for name, m in policy.named_modules()}
    assert policy.model.dit.training
    policy.reset()
    policy.select_action(pre(pre_obs(LeRobotDataset("local/synthetic", root=root))))
    assert {name: m.training for name, m in policy.named_modules()} == flags

    # acting: one frame per call (what lerobot-eval feeds), two environments
    policy.eval()
    frames = LeRobotDataset("local/synthetic", root=root)

    def step(i):
        items = [frames[i], frames[40 + i]]
        obs = {k: torch.stack([it[k] for it in items]) for k in
               ("observation.images.agentview", "observation.images.eye_in_hand", "observation.state")}  # fmt: skip
        obs["task"] = [it["task"] for it in items]
        return post(policy.select_action(pre(obs)))

    policy.reset()
    first = [step(i) for i in range(10)]
    assert all(a.shape == (2, 7) and torch.isfinite(a).all() for a in first)
    queries = [p.last_query["step"] for p in policy._online]
    assert queries == [8, 8]  # queried at steps 0 and 8 (n_action_steps = 8), not every step
    assert len(policy._online[0].executed) == 8  # the executed-action history is the last K = 8
    gripper = torch.stack(first)[..., 6]
    lo, hi = meta.stats["action"]["min"][6], meta.stats["action"]["max"][6]
    assert (
        torch.isclose(gripper, torch.tensor(float(lo)))
        .logical_or(torch.isclose(gripper, torch.tensor(float(hi))))
        .all()
    )
    policy.reset()
    assert policy._online == []
    again = [step(i) for i in range(10)]
    for a, b in zip(first, again, strict=True):  # a fresh episode with the same seeds acts the same
        torch.testing.assert_close(a, b)
    policy.reset()
    chunk = policy.predict_action_chunk(pre(pre_obs(frames)))
    assert chunk.shape == (1, 16, 7) and torch.isfinite(chunk).all()

    # save / load through LeRobot's from_pretrained: the trained parts and statistics come back
    policy.save_pretrained(tmp_path / "ckpt")
    pre.save_pretrained(tmp_path / "ckpt")
    post.save_pretrained(tmp_path / "ckpt")
    loaded = DeltaWAMPolicy.from_pretrained(tmp_path / "ckpt")
    given = DeltaWAMConfig.from_pretrained(tmp_path / "ckpt")
    DeltaWAMPolicy.from_pretrained(tmp_path / "ckpt", config=given)
    assert given.pretrained_path is None  # the caller's config is left as it was
    for k, v in policy.model.trained_state().items():
        torch.testing.assert_close(loaded.model.trained_state()[k], v, msg=k)
    # a state dict handed over (LeRobot's FSDP path) is what is written, not the module's own
    given = {k: v + 1 if k.startswith("model.dit.") else v for k, v in policy.state_dict().items()}
    policy.save_pretrained(tmp_path / "given", state_dict=given)
    written = DeltaWAMPolicy.from_pretrained(tmp_path / "given").model.trained_state()
    dit = next(k for k in written if k.startswith("dit."))
    torch.testing.assert_close(written[dit], policy.model.trained_state()[dit] + 1)
    with pytest.raises(ValueError, match="lacks"):
        policy.save_pretrained(tmp_path / "partial", state_dict={k: v for k, v in given.items() if "dit." not in k})
    # lerobot-eval always overrides the rename and device steps (pitfall 3): they must be there
    overrides = {"device_processor": {"device": "cpu"}, "rename_observations_processor": {"rename_map": {}}}
    pre2, _ = make_pre_post_processors(loaded.config, pretrained_path=str(tmp_path / "ckpt"),
                                       preprocessor_overrides=overrides)  # fmt: skip
    loaded.reset()
    policy.reset()
    obs = pre_obs(frames)
    torch.testing.assert_close(loaded.select_action(pre2(obs)), policy.select_action(pre(obs)))

    # deltawam eval / deploy take the folder as lerobot-train left it: the statistics of its saved processors, the
    # same function as LeRobot's pre -> policy -> post
    core = DeltaWAM.from_pretrained(tmp_path / "ckpt")
    assert checkpoint_identity(str(tmp_path / "ckpt"))["config"]["cameras"] == ["agentview", "eye_in_hand"]
    assert np.allclose(core.normalizer.stats()["action"]["max"], meta.stats["action"]["max"])
    online = OnlinePolicy(core, seed=0)
    policy.reset()
    for i in range(10):
        item = pre_obs(frames, i)
        expected = post(policy.select_action(pre(item)))[0]
        observation = policy.observations(item)[0]
        if i == 0:
            online.reset(observation["instruction"])
        torch.testing.assert_close(torch.from_numpy(online.select_action(observation)), expected, atol=1e-5, rtol=0)


def pre_obs(frames, i: int = 5) -> dict:
    item = frames[i]
    obs = {k: item[k][None] for k in ("observation.images.agentview", "observation.images.eye_in_hand",
                                      "observation.state")}  # fmt: skip
    obs["task"] = [item["task"]]
    return obs


def test_plugin_discovery_leaves_the_async_server_alone(tmp_path):
    """`--policy.discover_packages_path=deltawam.lerobot` imports every submodule of the package (LeRobot's
    `load_plugin`): none may import LeRobot's async server, which writes ./logs as it is imported and needs grpc."""
    import subprocess

    code = ("import sys; from lerobot.configs.parser import load_plugin; load_plugin('deltawam.lerobot'); "
            "print(sorted(m for m in sys.modules if 'async_inference' in m or 'deltawam.serving' in m))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
    assert not (tmp_path / "logs").exists()


def test_lerobot_train_cli_drives_the_policy(dataset, tmp_path, monkeypatch):
    """`lerobot-train --policy.type=deltawam --policy.discover_packages_path=deltawam.lerobot` (LeRobot's own entry
    point, in this process), then its checkpoint loaded back the way lerobot-eval does (`--policy.path`)."""
    from lerobot.scripts import lerobot_train

    root, meta = dataset
    run = tmp_path / "run"
    argv = ["lerobot-train", "--policy.type=deltawam", "--policy.discover_packages_path=deltawam.lerobot",
            "--policy.preset=tiny", "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.n_action_steps=4",
            "--dataset.repo_id=local/synthetic", f"--dataset.root={root}", "--steps=2", "--batch_size=2",
            f"--output_dir={run}", "--num_workers=0", "--save_freq=2", "--log_freq=1",
            "--wandb.enable=false"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    lerobot_train.main()
    ckpt = run / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt.parent / "training_state" / "training_step.json").read_text())["step"] == 2
    config = PreTrainedConfig.from_pretrained(ckpt)
    assert isinstance(config, DeltaWAMConfig) and config.cameras == ["agentview", "eye_in_hand"]
    config.pretrained_path = ckpt
    policy = make_policy(config, ds_meta=meta)
    saved = load_file(ckpt / "model.safetensors")
    for k, v in policy.model.trained_state().items():
        torch.testing.assert_close(v, saved["model." + k], msg=k)
    pre, post = make_pre_post_processors(config, pretrained_path=str(ckpt),
                                         preprocessor_overrides={"device_processor": {"device": "cpu"}})  # fmt: skip
    policy.reset()
    frames = LeRobotDataset("local/synthetic", root=root)
    actions = [post(policy.select_action(pre(pre_obs(frames)))) for _ in range(5)]
    assert all(a.shape == (1, 7) for a in actions) and policy._online[0].last_query["step"] == 4  # every 4 steps


def test_wrong_features_are_refused(dataset):
    _, meta = dataset
    with pytest.raises(ValueError, match="cameras"):
        make_policy(tiny_config(cameras=["front", "wrist"]), ds_meta=meta)
    assert np.isfinite(meta.stats["action"]["max"]).all()


def test_inference_precision_reaches_the_online_policies_and_bf16_weights_is_refused(dataset):
    root, meta = dataset
    frames = LeRobotDataset("local/synthetic", root=root)
    config = tiny_config(inference_precision="bf16")
    policy = make_policy(config, ds_meta=meta).eval()
    pre, _ = make_pre_post_processors(config, dataset_stats=meta.stats)
    policy.reset()
    action = policy.select_action(pre(pre_obs(frames)))
    assert torch.isfinite(action).all() and [p.precision for p in policy._online] == ["bf16"]
    assert next(policy.model.dit.parameters()).dtype == torch.float32  # the weights training updates stay fp32
    with pytest.raises(ValueError, match="inference_precision"):
        tiny_config(inference_precision="bf16-weights")


def test_inference_graph_reaches_the_online_policies(dataset):
    from deltawam import online

    _, meta = dataset
    policy = make_policy(tiny_config(inference_graph=True), ds_meta=meta).eval()
    lanes = policy._policies([{"instruction": "a"}, {"instruction": "b"}])
    assert all(p.answer is not online.answer_query for p in lanes)  # compiled whole (at the first query)
    assert make_policy(tiny_config(), ds_meta=meta)._policies([{"instruction": "a"}])[0].answer is online.answer_query


def test_a_saved_policy_stands_alone_and_pushes_everything_it_needs(dataset, tmp_path, monkeypatch):
    """`--policy.world=FOLDER` takes the world's architecture and frozen parts from its pipeline.json; the saved
    policy then loads and acts the same with the training folders gone, and `push_to_hub` uploads all of it."""
    from deltawam.configuration_deltawam import WAMConfig
    from deltawam.parts import random_tokenizer
    from deltaworld.modeling_deltaworld import DeltaWorld
    from deltaworld.pipeline import write_pipeline
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig

    root, meta = dataset
    wam = WAMConfig.tiny()
    training = tmp_path / "training"
    random_tokenizer(dataclasses.replace(wam, init_seed=5)).save_pretrained(training / "tokenizer")
    torch.manual_seed(3)
    DeltaWorld(wam.world_config).save_pretrained(training / "world")
    write_pipeline(training / "world", wam.backbone, str(training / "tokenizer"), wam.text, wam.resolution)
    world_weights = load_file(training / "world" / "model.safetensors")
    tokenizer_weights = load_file(training / "tokenizer" / "model.safetensors")

    config = tiny_config(world=str(training / "world"))
    policy = make_policy(config, ds_meta=meta).eval()
    assert policy.model.config.tokenizer == str(training / "tokenizer")
    for k, v in world_weights.items():  # the world it starts from, not a random one
        torch.testing.assert_close(policy.model.world.state_dict()[k], v, msg=k)
    policy.save_pretrained(tmp_path / "ckpt")
    shutil.rmtree(training)

    frames = LeRobotDataset("local/synthetic", root=root)
    saved = PreTrainedConfig.from_pretrained(tmp_path / "ckpt")
    saved.pretrained_path = tmp_path / "ckpt"  # what lerobot-eval --policy.path does
    for loaded in (make_policy(saved, ds_meta=meta), DeltaWAMPolicy.from_pretrained(tmp_path / "ckpt")):
        for k, v in tokenizer_weights.items():
            torch.testing.assert_close(loaded.model.tokenizer.state_dict()[k], v, msg=k)
        for k, v in policy.model.trained_state().items():
            torch.testing.assert_close(loaded.model.trained_state()[k], v, msg=k)
        loaded.reset()
        policy.reset()
        torch.testing.assert_close(loaded.select_action(pre_obs(frames)), policy.select_action(pre_obs(frames)))

    uploaded = {}

    class Api:  # huggingface_hub's HfApi up to the network: what would be uploaded is kept
        def create_repo(self, repo_id, **kw):
            return type("Repo", (), {"repo_id": repo_id})()

        def upload_folder(self, repo_id, folder_path, allow_patterns=None, ignore_patterns=None, **kw):
            from huggingface_hub.utils import filter_repo_objects

            files = [p.relative_to(folder_path).as_posix() for p in Path(folder_path).rglob("*") if p.is_file()]
            for rel in filter_repo_objects(files, allow_patterns=allow_patterns, ignore_patterns=ignore_patterns):
                (tmp_path / "uploaded" / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(Path(folder_path) / rel, tmp_path / "uploaded" / rel)
            uploaded["repo"] = repo_id
            return type("Commit", (), {"repo_url": type("Url", (), {"url": "offline"})()})()

    monkeypatch.setattr("lerobot.policies.pretrained.HfApi", Api)
    monkeypatch.setattr("huggingface_hub.repocard.RepoCard.validate", lambda *a, **kw: None)  # a Hub request too
    policy.config.repo_id = "user/deltawam-test"
    train_cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/synthetic", root=str(root)),
                                    policy=policy.config)  # fmt: skip
    policy.push_model_to_hub(train_cfg)
    assert uploaded["repo"] == "user/deltawam-test"
    files = {p.relative_to(tmp_path / "uploaded").as_posix() for p in (tmp_path / "uploaded").rglob("*.*")}
    assert {"config.json", "model.safetensors", "deltawam.json", "tokenizer/model.safetensors",
            "tokenizer/config.json", "train_config.json"} <= files  # fmt: skip
    assert "stats.json" not in files  # the statistics are the processors' (lerobot-train pushes those itself)
    pushed = DeltaWAMPolicy.from_pretrained(tmp_path / "uploaded")
    pushed.reset()
    policy.reset()
    torch.testing.assert_close(pushed.select_action(pre_obs(frames)), policy.select_action(pre_obs(frames)))


def test_the_built_in_task_is_a_lerobot_env(dataset):
    """`--env.type=deltawam_pickplace` through LeRobot's own factory and observation conversion: the features it
    declares are those its observations carry, and a policy acts on them."""
    from deltawam.lerobot import DeltaWAMPickPlaceEnv
    from lerobot.envs.configs import EnvConfig
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    _, meta = dataset
    assert EnvConfig.get_choice_class("deltawam_pickplace") is DeltaWAMPickPlaceEnv
    cfg = DeltaWAMPickPlaceEnv(resolution=32, episode_length=6, perturbation="language", severity=1.0)
    envs = make_env(cfg, n_envs=2)
    env = envs["deltawam_pickplace"][0]
    obs, info = env.reset(seed=[0, 1])
    batch = preprocess_observation(obs)
    features = env_to_policy_features(cfg)
    assert {k: tuple(v.shape) for k, v in batch.items()} == {k: (2, *f.shape) for k, f in features.items()
                                                             if k != "action"}  # fmt: skip
    assert env.call("_max_episode_steps")[0] == 6 and not any(info["is_success"])
    tasks = list(env.call("task_description"))
    assert all(tasks) and tasks == list(env.call("task"))  # the language family's rewrite is what LeRobot reads

    policy = make_policy(tiny_config(), ds_meta=meta).eval()
    pre, post = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    policy.reset()
    for _ in range(3):
        batch = preprocess_observation(obs) | {"task": tasks}
        action = post(policy.select_action(pre(batch)))
        assert action.shape == (2, 7)
        obs, _, _, _, info = env.step(action.numpy())
    assert "is_success" in info
    env.close()
