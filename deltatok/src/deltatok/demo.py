"""`deltatok demo`: the whole loop offline: generate videos, train a tiny DeltaTok on them, evaluate, and draw
reconstructions."""

from pathlib import Path

from deltawam_common.synthetic import make_video_folder

from deltatok.configs import DemoConfig, EvalConfig, ReconstructConfig
from deltatok.evaluate import evaluate, markdown_table, reconstruct
from deltatok.train import train


def demo(config: DemoConfig) -> None:
    out = Path(config.out)
    videos = make_video_folder(out / "videos", num_classes=2, per_class=config.num_videos // 2, num_frames=75)
    config.train.data.source, config.train.out = str(videos), str(out / "train")
    model_dir = train(config.train)
    held_out = make_video_folder(out / "held-out", num_classes=1, per_class=1, seed=config.num_videos, num_frames=75)
    data = EvalConfig().data
    data.source, data.resolution = str(held_out), config.train.data.resolution
    metrics = evaluate(
        EvalConfig(
            tokenizer=str(model_dir), data=data, backbone=config.train.backbone, num_pairs=64, out=str(out / "eval")
        )
    )
    video = next(held_out.rglob("*.mp4"))
    recon = reconstruct(
        ReconstructConfig(
            video=str(video),
            tokenizer=str(model_dir),
            backbone=config.train.backbone,
            resolution=config.train.data.resolution,
            out=str(out / "reconstruct"),
        )
    )
    print("\nheld-out pairs, reconstruction of the current frame's DINO features:\n" + markdown_table(metrics))
    print(f"\npictures: {out / 'eval' / 'pairs.png'}, {recon['picture']}\nmodel: {model_dir}")
