"""The command line: `deltaworld predict` on a generated mp4, `eval`, presets, and errors that say what to change."""

import dataclasses
import json
from pathlib import Path

import pytest
import torch
from conftest import randomise
from deltatok.configuration_deltatok import RGBHeadConfig
from deltatok.modeling_rgb_head import RGBHead
from deltawam_common.cli import UsageError
from deltawam_common.synthetic import make_moving_shapes_video
from deltaworld.cli import main, parse
from deltaworld.configs import FinetuneConfig, PretrainConfig
from deltaworld.configuration_deltaworld import DeltaWorldConfig, TextEncoderConfig
from deltaworld.modeling_deltaworld import DeltaWorld
from deltaworld.pipeline import write_pipeline


@pytest.fixture(scope="module")
def world_dir(assets, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("world")
    model = randomise(DeltaWorld(dataclasses.replace(DeltaWorldConfig.tiny(), text_dim=0)))
    with torch.no_grad():
        model.predictor.blocks[0].layer_scale1.lambda1.fill_(0.5)
    model.save_pretrained(folder)
    write_pipeline(folder, assets["backbone"], assets["tokenizer"], TextEncoderConfig(model=""), 32)
    return folder


def test_predict_on_a_generated_mp4(world_dir, tmp_path):
    video = make_moving_shapes_video(tmp_path / "clip.mp4", num_frames=16, height=48, width=64)
    out = tmp_path / "pred"
    main(["predict", str(video), "--context", "4", "--horizon", "6", "--samples", "3", "--world", str(world_dir),
          "--out", str(out)])  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text())
    # 16 frames at stride 2: 4 context + 4 future frames exist, the last 2 predicted steps have no ground truth.
    assert metrics["ground_truth_steps"] == 4 and metrics["horizon"] == [1, 2, 3, 4]
    methods = {"copy_last", "best_of_k", "mean_of_k", "per_sample", "decoded_gt_tokens"}
    assert metrics["num_samples"] == 3 and set(metrics["mse"]) == methods
    assert len(metrics["future_times_s"]) == 6
    for name in ("prediction.png", "prediction.mp4", "metrics.png", "config.json"):
        assert (out / name).stat().st_size > 0, name
    from matplotlib.image import imread

    assert imread(out / "prediction.png").shape[0] >= 5 * 16  # input, ground truth and 3 sample rows of 2x2 patches


def test_predict_draws_rgb_futures_with_a_head(world_dir, tmp_path):
    head = RGBHead(RGBHeadConfig.tiny())
    head.save_pretrained(tmp_path / "head")
    video = make_moving_shapes_video(tmp_path / "clip.mp4", num_frames=16, height=48, width=64)
    out = tmp_path / "pred"
    main(["predict", str(video), "--context", "4", "--horizon", "6", "--samples", "2", "--world", str(world_dir),
          "--rgb-head", str(tmp_path / "head"), "--out", str(out)])  # fmt: skip
    scores = json.loads((out / "metrics.json").read_text())["psnr_db"]
    assert scores["horizon"] == [1, 2, 3, 4]  # the video holds 4 future frames of the 6 predicted
    for name in ("copy_last", "best_of_k", "mean_of_k", "per_sample", "truth_via_head"):
        assert len(scores[name]) == 4 and all(0 < v < 100 for v in scores[name]), name
    from matplotlib.image import imread

    strip = imread(out / "prediction-rgb.png")
    assert strip.shape[0] >= 4 * 128 and strip.shape[1] >= 10 * 128  # 4 rows (truth, via head, 2 samples), 10 steps
    assert (out / "prediction-rgb.mp4").stat().st_size > 0


def test_eval_scores_and_draws_forecasts_as_rgb(world_dir, assets, tmp_path):
    from deltaworld.configs import ClipConfig, EvalConfig
    from deltaworld.evaluate import evaluate

    RGBHead(RGBHeadConfig.tiny()).save_pretrained(tmp_path / "head")
    config = EvalConfig(data=ClipConfig(sources=[assets["videos"]], resolution=32, augment=False, seed=1),
                        world=str(world_dir), context=2, horizon=3, samples=2, num_clips=3, batch_size=2,
                        rgb_head=str(tmp_path / "head"), rgb_clips_shown=2, out=str(tmp_path / "eval"))  # fmt: skip
    rgb = evaluate(config)["rgb"]
    assert set(rgb) >= {"copy_last", "best_of_k", "mean_of_k", "per_sample", "truth_via_head", "beats_copy_last"}
    assert all(len(rgb[m]) == 3 for m in ("copy_last", "best_of_k", "truth_via_head"))
    from matplotlib.image import imread

    picture = imread(rgb["picture"])
    assert picture.shape[0] >= 2 * 3 * 96 and picture.shape[1] >= 5 * 96  # 2 clips x 3 rows, 5 frames each
    saved = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert saved["rgb"]["truth_via_head"] == rgb["truth_via_head"]


def test_eval_tells_a_model_that_reads_the_instruction_from_one_that_ignores_it(assets, tmp_path):
    from deltaworld.configs import ClipConfig, EvalConfig
    from deltaworld.evaluate import evaluate

    def score(model: DeltaWorld, name: str) -> dict:
        model.save_pretrained(tmp_path / name)
        text = TextEncoderConfig(model=assets["text"])
        write_pipeline(tmp_path / name, assets["backbone"], assets["tokenizer"], text, 32)
        data = ClipConfig(sources=[assets["lerobot"]], resolution=32, fixed_stride=2, augment=False, seed=1)
        return evaluate(EvalConfig(data=data, world=str(tmp_path / name), context=2, horizon=3, samples=2,
                                   num_clips=6, batch_size=6, out=str(tmp_path / name / "eval")))  # fmt: skip

    reading = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    scores = score(reading, "reads")
    for metric in ("mse", "token_mse"):  # in the maps, and in the tokens themselves
        own, wrong = scores[metric]["mean_of_k"], scores[metric]["mean_of_k_other_instruction"]
        assert all(abs(w - m) > 1e-7 for w, m in zip(wrong, own, strict=True)), metric
    # the evaluation tokenizes each clip once and hands the tokens on: the same forecast and truth as from the maps
    from deltaworld.data import ClipDataset
    from deltaworld.world import WorldModel

    wm = WorldModel.load(str(tmp_path / "reads"))
    clips = ClipDataset(ClipConfig(sources=[assets["lerobot"]], num_frames=5, resolution=32, fixed_stride=2,
                                   augment=False, seed=1), 3)  # fmt: skip
    batch = torch.utils.data.default_collate([clips[i] for i in range(3)])
    features, times, words = wm.features(batch["frames"]), batch["times"], list(batch["instruction"])
    tokens, noise = wm.tokenize(features), wm.world.sample_noise(3, 3, 2)
    given = wm.forecast(features[:, :2], times[:, :2], times[:, 2:], 2, words, noise, tokens[:, :2])
    for a, b in zip(given, wm.forecast(features[:, :2], times[:, :2], times[:, 2:], 2, words, noise), strict=True):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(wm.decode_truth(features, 2, 1, tokens), wm.decode_truth(features, 2, 1))
    with torch.no_grad():  # the language layer back at its zero init: the same model, deaf to the instruction
        reading.language.fc2.weight.zero_()
        reading.language.fc2.bias.zero_()
    deaf = score(reading, "deaf")
    for metric in ("mse", "token_mse"):
        assert deaf[metric]["mean_of_k_other_instruction"] == deaf[metric]["mean_of_k"]
    assert deaf["reads_instruction"] is False and deaf["reads_instruction_in_tokens"] is False


def test_predict_bad_input_says_what_to_change(world_dir, tmp_path, capsys):
    short = make_moving_shapes_video(tmp_path / "short.mp4", num_frames=5, height=32, width=32)
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"\x00" * 100)
    for video, says in ((short, "lower --context or --stride"), (broken, "broken.mp4")):
        assert main(["predict", str(video), "--world", str(world_dir), "--out", str(tmp_path / "o")]) == 1
        err = capsys.readouterr().err  # (progress bars before it, on stderr as they should be)
        last = err.strip().splitlines()[-1]
        assert last.startswith("deltaworld: ") and says in last and "Traceback" not in err, err


def test_commands_presets_and_fields():
    config, _ = parse(["train", "pretrain"])
    assert config == PretrainConfig.paper() and config.num_candidates == 256 and config.weight_decay == 0.4
    config, _ = parse(["train", "finetune", "--preset", "tiny", "--data.sources", "a", "b", "--num-candidates", "16"])
    assert isinstance(config, FinetuneConfig) and config.data.sources == ["a", "b"] and config.num_candidates == 16
    assert FinetuneConfig.paper().init == "Amazon-FAR/deltaworld-kinetics" and FinetuneConfig.paper().text.model
    config, _ = parse(["predict", "clip.mp4", "--horizon", "3"])
    assert config.video == "clip.mp4" and config.horizon == 3 and config.context == 4
    with pytest.raises(UsageError, match="usage: deltaworld"):
        parse(["train", "nothing"])
    with pytest.raises(UsageError, match="unknown preset"):
        parse(["bench", "--preset", "huge"])
