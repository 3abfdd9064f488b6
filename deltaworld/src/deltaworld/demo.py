"""`deltaworld demo`: the whole loop offline on generated data, with tiny models, on a CPU.

Generated moving-shapes videos -> a tiny DeltaTok trained on them (frozen from then on) -> DeltaWorld pretraining on
the videos -> fine-tuning with instructions on a generated 2-camera LeRobot dataset (through the token cache) ->
forecast metrics on held-out clips against copy-last -> `predict` on a held-out video.
"""

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from deltatok.synthetic import make_video_folder
from deltatok.train import TrainConfig as TokenizerTrainConfig
from deltatok.train import train as train_tokenizer

from deltaworld.configuration import TextEncoderConfig
from deltaworld.evaluate import EvalConfig, evaluate
from deltaworld.language import build_tiny_text_encoder
from deltaworld.predict import PredictConfig, predict
from deltaworld.synthetic import make_lerobot_dataset, make_tiny_backbone
from deltaworld.train import FinetuneConfig, PretrainConfig, train


@dataclass
class DemoConfig:
    out: str = "runs/deltaworld-demo"
    tokenizer: TokenizerTrainConfig = field(default_factory=TokenizerTrainConfig.tiny)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig.tiny)
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig.tiny)
    num_videos: int = 6
    num_episodes: int = 6
    eval_clips: int = 32

    @classmethod
    def paper(cls) -> "DemoConfig":
        return cls()


def demo(config: DemoConfig) -> dict:
    out = Path(config.out)
    res = config.pretrain.data.resolution
    videos = make_video_folder(out / "data" / "videos", num_classes=2, per_class=config.num_videos // 2, num_frames=60,
                               height=res * 2, width=res * 2)  # fmt: skip
    held_out = out / "data" / "held-out-videos"
    for i in range(2):
        make_video_folder(
            held_out / f"set{i}", num_classes=1, per_class=1, num_frames=60, height=res * 2, width=res * 2
        )
    robot = make_lerobot_dataset(out / "data" / "robot", num_episodes=config.num_episodes, length=40, size=res)
    robot_held_out = make_lerobot_dataset(
        out / "data" / "robot-held-out", num_episodes=2, length=40, size=res, seed=100
    )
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
    fine = dataclasses.replace(config.finetune, backbone=backbone, tokenizer=tokenizer, init=str(pretrained),
                               text=TextEncoderConfig(model=str(text)), cache=str(out / "token-cache-robot"),
                               out=str(out / "finetune"))  # fmt: skip
    fine.data = dataclasses.replace(fine.data, sources=[str(robot)])
    finetuned = train(fine)

    results = {}
    for name, world, source, gaps in (("pretrain-videos", pretrained, held_out, pre.data.gap_s),
                                      ("finetune-robot", finetuned, robot_held_out, fine.data.gap_s)):  # fmt: skip
        ev = EvalConfig(world=str(world), context=4, horizon=2, samples=8, num_clips=config.eval_clips,
                        out=str(out / "eval" / name))  # fmt: skip
        ev.data = dataclasses.replace(ev.data, sources=[str(source)], gap_s=gaps, resolution=res)
        results[name] = evaluate(ev)
    clip = next(held_out.rglob("*.mp4"))
    predict(PredictConfig(video=str(clip), world=str(pretrained), context=4, horizon=6, samples=4, stride=2,
                          out=str(out / "predict")))  # fmt: skip
    losses = {name: [json.loads(line)["loss"] for line in (out / name / "metrics.jsonl").open()]
              for name in ("pretrain", "finetune")}  # fmt: skip
    summary = {"loss_first_last": {k: (v[0], v[-1]) for k, v in losses.items()},
               "beats_copy_last": {k: r["beats_copy_last"] for k, r in results.items()}}  # fmt: skip
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return summary
