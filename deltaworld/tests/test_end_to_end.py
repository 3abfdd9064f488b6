"""The whole loop on generated data: tokenizer, pretraining on videos, fine-tuning with instructions on a 2-camera
LeRobot dataset through the token cache, held-out metrics, and predict."""

import dataclasses
import json
import sys

import pytest
from deltaworld.configs import DemoConfig
from deltaworld.demo import demo


@pytest.mark.slow
def test_demo_pretrain_then_finetune_runs_and_the_loss_falls(tmp_path):
    config = DemoConfig(out=str(tmp_path / "demo"), num_videos=4, num_episodes=4, eval_clips=4)
    config.tokenizer = dataclasses.replace(config.tokenizer, steps=10, batch_size=4)
    config.pretrain = dataclasses.replace(config.pretrain, steps=30, log_every=5)
    config.finetune = dataclasses.replace(config.finetune, steps=30, log_every=5)
    summary = demo(config)
    for stage in ("pretrain", "finetune"):
        losses = [json.loads(line)["loss"] for line in (tmp_path / "demo" / stage / "metrics.jsonl").open()]
        assert sum(losses[-3:]) < sum(losses[:3]), (stage, losses)
    for name in ("pretrain-videos", "finetune-robot"):
        metrics = json.loads((tmp_path / "demo" / "eval" / name / "metrics.json").read_text())
        assert metrics["num_clips"] == 4 and metrics["horizon"] == [1, 2]
        assert set(metrics["beats_copy_last"]) == {"mse_best_of_k", "mse_mean_of_k"}
        assert set(metrics["mse"]) >= {"copy_last", "best_of_k", "decoded_gt_tokens", "decoded_other_clip_tokens"}
    assert (tmp_path / "demo" / "predict" / "prediction.png").is_file()
    assert set(summary["loss_first_last"]) == {"pretrain", "finetune"}


def test_demo_without_lerobot_runs_the_video_part_and_says_so(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "lerobot", None)  # `pip install deltaworld` without the extra
    config = DemoConfig(out=str(tmp_path / "demo"), num_videos=2, eval_clips=2)
    config.tokenizer = dataclasses.replace(config.tokenizer, steps=2, batch_size=2)
    config.pretrain = dataclasses.replace(config.pretrain, steps=4, log_every=2)
    summary = demo(config)
    said = [line for line in capsys.readouterr().out.splitlines() if "not installed" in line]
    assert len(said) == 1 and "deltaworld[lerobot]" in said[0]
    assert set(summary["loss_first_last"]) == {"pretrain"} and set(summary["beats_copy_last"]) == {"pretrain-videos"}
    out = tmp_path / "demo"
    assert (out / "predict" / "prediction.png").is_file() and not (out / "finetune").exists()
