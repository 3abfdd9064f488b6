"""`deltaworld demo`: the whole loop offline on generated data, with tiny models, on a CPU.

Generated moving-shapes videos -> a tiny DeltaTok trained on them (frozen from then on) -> DeltaWorld pretraining on
the videos -> fine-tuning with instructions on a generated 2-camera LeRobot dataset (through the token cache) ->
forecast metrics on held-out clips against copy-last -> `predict` on a held-out video.

Held-out videos and episodes are drawn from seeds that no training video or episode uses.
"""

import dataclasses
import json
from pathlib import Path

import torch
from deltatok.train import train as train_tokenizer
from deltawam_common.synthetic import make_video_folder

from deltaworld.configs import DemoConfig, EvalConfig, PredictConfig
from deltaworld.configuration_deltaworld import TextEncoderConfig
from deltaworld.evaluate import evaluate
from deltaworld.language import build_tiny_text_encoder
from deltaworld.predict import predict
from deltaworld.synthetic import make_lerobot_dataset, make_tiny_backbone
from deltaworld.train import train


def demo(config: DemoConfig) -> dict:
    threads = torch.get_num_threads()
    torch.set_num_threads(config.threads if config.threads > 0 else threads)
    try:
        return run_demo(config)
    finally:
        torch.set_num_threads(threads)


def lerobot_installed() -> bool:
    try:
        import lerobot  # noqa: F401
    except ImportError:
        return False
    return True


def run_demo(config: DemoConfig) -> dict:
    robot_part = config.robot and lerobot_installed()
    if config.robot and not robot_part:
        print("deltaworld demo: lerobot is not installed, so the robot fine-tuning part is left out "
              "(pip install 'deltaworld[lerobot]' for it); running the video part")  # fmt: skip
    out = Path(config.out)
    res = config.pretrain.data.resolution
    per_class = config.num_videos // 2
    videos = make_video_folder(out / "data" / "videos", num_classes=2, per_class=per_class, num_frames=60,
                               height=res * 2, width=res * 2)  # fmt: skip
    held_out = make_video_folder(out / "data" / "held-out-videos", num_classes=2, per_class=2, num_frames=60,
                                 height=res * 2, width=res * 2, seed=10_000)  # fmt: skip
    backbone = make_tiny_backbone(out / "models" / "backbone")
    text = build_tiny_text_encoder(out / "models" / "text")

    tok = dataclasses.replace(config.tokenizer, backbone=backbone, out=str(out / "tokenizer"))
    tok.data = dataclasses.replace(tok.data, source=str(videos), resolution=res)
    tokenizer = str(train_tokenizer(tok))

    # Both stages read cached tokens: the frozen backbone and tokenizer see each frame once.
    pre = dataclasses.replace(config.pretrain, backbone=backbone, tokenizer=tokenizer, out=str(out / "pretrain"),
                              cache=str(out / "token-cache-videos"))  # fmt: skip
    pre.data = dataclasses.replace(pre.data, sources=[str(videos)], augment=False)
    pretrained = train(pre)
    evals = [("pretrain-videos", pretrained, held_out, pre.data.gap_s)]
    if robot_part:
        robot = make_lerobot_dataset(out / "data" / "robot", num_episodes=config.num_episodes, length=40, size=res)
        robot_held_out = make_lerobot_dataset(out / "data" / "robot-held-out", num_episodes=4, length=40, size=res,
                                              seed=20_000)  # fmt: skip
        fine = dataclasses.replace(config.finetune, backbone=backbone, tokenizer=tokenizer, init=str(pretrained),
                                   text=TextEncoderConfig(model=str(text)), cache=str(out / "token-cache-robot"),
                                   out=str(out / "finetune"))  # fmt: skip
        fine.data = dataclasses.replace(fine.data, sources=[str(robot)])
        evals.append(("finetune-robot", train(fine), robot_held_out, fine.data.gap_s))

    results = {}
    for name, world, source, gaps in evals:
        ev = EvalConfig(world=str(world), context=4, horizon=2, samples=8, num_clips=config.eval_clips,
                        out=str(out / "eval" / name))  # fmt: skip
        ev.data = dataclasses.replace(ev.data, sources=[str(source)], gap_s=gaps, resolution=res)
        results[name] = evaluate(ev)
    clip = next(held_out.rglob("*.mp4"))
    predict(PredictConfig(video=str(clip), world=str(pretrained), context=4, horizon=6, samples=4, stride=2,
                          out=str(out / "predict")))  # fmt: skip
    losses = {name: [json.loads(line)["loss"] for line in (out / name / "metrics.jsonl").open()]
              for name in ("pretrain", "finetune")[: 1 + robot_part]}  # fmt: skip
    summary = {"loss_first_last": {k: (v[0], v[-1]) for k, v in losses.items()},
               "beats_copy_last": {k: r["beats_copy_last"] for k, r in results.items()}}  # fmt: skip
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return summary
