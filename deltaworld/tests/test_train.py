"""Training: pretrain on videos, exact resume, fine-tune on a LeRobot dataset with instructions through the cache."""

import dataclasses
import json

import pytest
import torch
from deltaworld.configs import FinetuneConfig, PretrainConfig
from deltaworld.configuration_deltaworld import TextEncoderConfig
from deltaworld.modeling_deltaworld import DeltaWorld
from deltaworld.train import train
from safetensors.torch import load_file


def pretrain_config(assets, out, steps):
    c = PretrainConfig.tiny()
    c.data = dataclasses.replace(c.data, sources=[assets["videos"]], num_frames=4, resolution=32)
    return dataclasses.replace(c, backbone=assets["backbone"], tokenizer=assets["tokenizer"], out=str(out),
                               steps=steps, batch_size=2, num_candidates=8, save_every=2, log_every=1)  # fmt: skip


def test_pretrain_resume_is_exact_and_checkpoints_are_complete(assets, tmp_path):
    straight = train(pretrain_config(assets, tmp_path / "a", 4))
    train(pretrain_config(assets, tmp_path / "b", 2))  # "killed" after step 2 ...
    resumed = train(dataclasses.replace(pretrain_config(assets, tmp_path / "b", 4), resume=True))  # ... and resumed
    a, b = load_file(straight / "model.safetensors"), load_file(resumed / "model.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=0, rtol=0, msg=k)
    ckpt = tmp_path / "a" / "checkpoints"
    assert (ckpt / "latest").read_text().strip() == "step-0000004"
    assert {p.name for p in (ckpt / "step-0000004").iterdir()} == {
        "model.safetensors",
        "config.json",
        "training_state.pt",
    }
    saved = json.loads((tmp_path / "a" / "config.json").read_text())
    assert saved["steps"] == 4 and saved["data"]["sources"] == [assets["videos"]]
    logs = [json.loads(line) for line in (tmp_path / "a" / "metrics.jsonl").open()]
    assert [r["step"] for r in logs] == [1, 2, 3, 4] and all(r["loss"] > 0 for r in logs)
    assert json.loads((straight / "pipeline.json").read_text())["tokenizer"] == assets["tokenizer"]


def test_finetune_from_pretraining_with_language_and_token_cache(assets, tmp_path):
    pretrained = train(pretrain_config(assets, tmp_path / "pre", 2))
    c = FinetuneConfig.tiny()
    c.data = dataclasses.replace(c.data, sources=[assets["lerobot"]], cameras=["front", "wrist"], num_frames=4,
                                 resolution=32)  # fmt: skip
    c = dataclasses.replace(c, backbone=assets["backbone"], tokenizer=assets["tokenizer"], init=str(pretrained),
                            text=TextEncoderConfig(model=assets["text"]), cache=str(tmp_path / "cache"),
                            out=str(tmp_path / "fine"), steps=3, batch_size=2, num_candidates=8)  # fmt: skip
    final = train(c)
    model = DeltaWorld.from_pretrained(final)
    pre = DeltaWorld.from_pretrained(pretrained)
    assert model.language is not None and pre.language is None
    # Language and camera embeddings were trained away from their zero init.
    assert model.language.fc2.weight.abs().max() > 0 and model.camera_keys.weight[:2].abs().max() > 0
    assert (tmp_path / "cache" / "index.json").is_file()
    # A cache built for other data is refused, naming what differs.
    with pytest.raises(ValueError, match="rebuild it"):
        train(dataclasses.replace(c, data=dataclasses.replace(c.data, resolution=48), out=str(tmp_path / "x")))


def test_mismatched_parts_fail_with_what_to_change(assets, tmp_path):
    c = pretrain_config(assets, tmp_path / "m", 1)
    with pytest.raises(ValueError, match="make them equal"):
        train(dataclasses.replace(c, model=dataclasses.replace(c.model, token_dim=128)))
    with pytest.raises(ValueError, match="no-augment"):
        train(dataclasses.replace(c, cache=str(tmp_path / "cache")))


def test_a_run_killed_while_saving_leaves_the_previous_checkpoint_as_latest(assets, tmp_path, monkeypatch):
    import deltawam_common.engine

    real_save = deltawam_common.engine.save_file
    calls = []

    def dying_save(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:  # the second checkpoint dies half-way
            raise KeyboardInterrupt
        return real_save(*args, **kwargs)

    monkeypatch.setattr(deltawam_common.engine, "save_file", dying_save)
    with pytest.raises(KeyboardInterrupt):
        train(dataclasses.replace(pretrain_config(assets, tmp_path / "k", 4), save_every=1))
    ckpt = tmp_path / "k" / "checkpoints"
    assert (ckpt / "latest").read_text().strip() == "step-0000001"
    assert {p.name for p in (ckpt / "step-0000001").iterdir()} == {
        "model.safetensors",
        "config.json",
        "training_state.pt",
    }
    monkeypatch.setattr(deltawam_common.engine, "save_file", real_save)
    train(dataclasses.replace(pretrain_config(assets, tmp_path / "k", 2), resume=True))  # resumes from step 1
    logs = [json.loads(line)["step"] for line in (tmp_path / "k" / "metrics.jsonl").open()]
    assert logs[-1] == 2 and logs == sorted(set(logs))  # step 2 ran again after the kill, and is logged once
