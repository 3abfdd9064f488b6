import dataclasses
import json

import pytest
from deltatok.bench import run as bench
from deltatok.cli import main, parse
from deltatok.configs import BenchConfig, ReconstructConfig, TrainConfig
from deltatok.configuration_deltatok import BackboneConfig
from deltatok.evaluate import reconstruct
from deltawam_common.cli import UsageError

from deltatok import DeltaTok, DeltaTokConfig


def test_presets_and_overrides_map_to_fields():
    config, _ = parse(["train", "--preset", "tiny", "--data.source", "/videos", "--lr", "0.0005", "--no-bf16"])
    assert isinstance(config, TrainConfig)
    assert config.model == DeltaTokConfig.tiny() and config.backbone.random_init
    assert (config.data.source, config.lr, config.bf16) == ("/videos", 0.0005, False)
    paper, _ = parse(["train"])
    assert paper.model == DeltaTokConfig.paper() and paper.grad_clip == 0.01 and paper.warmup_steps == 5000


def test_unknown_preset_and_command_fail_clearly():
    with pytest.raises(UsageError, match="unknown preset 'huge'"):
        parse(["train", "--preset", "huge"])
    with pytest.raises(UsageError, match="usage: deltatok"):
        parse(["fly"])


def test_reconstruct_writes_pictures_and_metrics(video_folder, tmp_path):
    tokenizer = DeltaTok(DeltaTokConfig.tiny())
    video = next(video_folder.rglob("*.mp4"))
    config = ReconstructConfig(
        video=str(video), backbone=BackboneConfig.tiny(), resolution=32, num_frames=5, out=str(tmp_path)
    )
    result = reconstruct(config, tokenizer)
    assert len(result["frames"]) == 5
    first = result["frames"][1]
    # an untrained decoder is nearly copy-previous: the one-step decode scores like it
    assert first["one_step"]["cosine"] == pytest.approx(first["copy_previous"]["cosine"], abs=0.02)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["config"]["num_frames"] == 5
    assert (tmp_path / "reconstruction.png").stat().st_size > 1000


def test_train_command_end_to_end(video_folder, tmp_path):
    main(
        [
            "train",
            "--preset",
            "tiny",
            "--data.source",
            str(video_folder),
            "--out",
            str(tmp_path),
            "--steps",
            "3",
            "--batch-size",
            "2",
        ]
    )
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["steps"] == 3 and saved["data"]["source"] == str(video_folder)
    assert DeltaTok.from_pretrained(tmp_path / "model").config == DeltaTokConfig.tiny()


def test_bench_prints_a_table(capsys):
    rows = bench(dataclasses.replace(BenchConfig.tiny(), parts=["backbone", "encoder", "decoder", "rgb_head"]))
    assert {r["part"] for r in rows} == {"backbone", "encoder", "decoder", "rgb_head"}
    assert all(r["ms_per_frame"] > 0 and r["gflop_per_frame"] > 0 and r["of_matmul"] > 0 for r in rows)
    assert "| part | px | batch |" in capsys.readouterr().out
    with pytest.raises(UsageError, match="unknown --parts"):
        parse(["bench", "--parts", "backbone", "painter"])
