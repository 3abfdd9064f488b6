"""The contract LeRobot's generic policy tests (v0.6.1 `tests/policies/test_policies.py`) hold every policy to, for
the plugin at its tiny preset (the paper preset downloads gated weights): found by name, built from a dataset's
features, saved and loaded back whole, saved from a handed state dict, state and action features picked among several
keys, and actions for an observation without a task. Fresh policies differ (the seed is drawn, as LeRobot's own
policies' initialisation is) and the saved one has moved off its initial weights, so a load that did nothing cannot
pass."""

import pytest
import torch
from deltawam.lerobot import DeltaWAMConfig, DeltaWAMPolicy
from huggingface_hub.constants import SAFETENSORS_SINGLE_FILE
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.factory import get_policy_class, make_policy_config, make_pre_post_processors

FEATURES = {  # one square camera, 6-d state and action: LeRobot's dummy dataset features
    "observation.images.laptop": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 84, 84)),
    "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(6,)),
}
ACTION = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(6,))}


def config(**kw) -> DeltaWAMConfig:
    cfg = make_policy_config("deltawam", preset="tiny", device="cpu", push_to_hub=False, **kw)
    cfg.input_features, cfg.output_features = dict(FEATURES), dict(ACTION)
    return cfg


def observation(task=None) -> dict:
    obs = {"observation.images.laptop": torch.rand(1, 3, 84, 84), "observation.state": torch.zeros(1, 6)}
    return obs if task is None else obs | {"task": task}


def test_found_by_name_with_paper_defaults():
    assert get_policy_class("deltawam") is DeltaWAMPolicy
    defaults = make_policy_config("deltawam")
    assert isinstance(defaults, DeltaWAMConfig) and defaults.preset == "paper" and defaults.wam_config().horizon == 16


def test_fresh_policies_differ_and_a_saved_one_loads_back_whole(tmp_path):
    torch.manual_seed(0)
    first, second = DeltaWAMPolicy(config()), DeltaWAMPolicy(config())
    assert first.model.config.state_dim == 6 and first.model.config.action_dim == 6
    assert first.config.init_seed != second.config.init_seed
    assert not all(torch.equal(a, b) for a, b in zip(first.parameters(), second.parameters(), strict=True))
    torch.manual_seed(0)
    assert DeltaWAMPolicy(config()).config.init_seed == first.config.init_seed  # --seed fixes it

    with torch.no_grad():  # as if trained: the saved seed alone would rebuild the initial weights
        for p in first.get_optim_params():
            p.add_(torch.randn_like(p))
    first.save_pretrained(tmp_path / "saved")
    loaded = DeltaWAMPolicy.from_pretrained(tmp_path / "saved", config=config())
    for (name, a), b in zip(first.named_parameters(), loaded.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)  # the frozen parts too


def test_saved_from_a_handed_state_dict_as_one_file(tmp_path):
    policy = DeltaWAMPolicy(config())
    policy.save_pretrained(tmp_path / "fsdp", state_dict=policy.state_dict())
    assert (tmp_path / "fsdp" / SAFETENSORS_SINGLE_FILE).is_file()
    assert not (tmp_path / "fsdp" / f"{SAFETENSORS_SINGLE_FILE}.index.json").exists()
    loaded = DeltaWAMPolicy.from_pretrained(tmp_path / "fsdp")
    for a, b in zip(policy.parameters(), loaded.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_state_and_action_are_picked_among_several_keys():
    cfg = config()
    cfg.input_features |= {"observation.state.arm": PolicyFeature(type=FeatureType.STATE, shape=(4,)),
                           "observation.state.gripper": PolicyFeature(type=FeatureType.STATE, shape=(2,))}  # fmt: skip
    cfg.output_features |= {"action.arm": PolicyFeature(type=FeatureType.ACTION, shape=(4,))}
    assert cfg.robot_state_feature == FEATURES["observation.state"] and cfg.action_feature == ACTION["action"]
    assert (cfg.wam_config().state_dim, cfg.wam_config().action_dim) == (6, 6)


@pytest.mark.parametrize("task", [None, "", [""], ["pick the block"]])
def test_acts_without_a_task_or_with_an_empty_one(task):
    policy = DeltaWAMPolicy(config()).eval()
    pre, post = make_pre_post_processors(policy.config)
    action = post(policy.select_action(pre(observation(task))))
    assert action.shape == (1, 6) and torch.isfinite(action).all()
