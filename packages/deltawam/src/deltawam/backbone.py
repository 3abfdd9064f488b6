"""`deltawam pretrain-backbone`: the built-in task's own frozen backbone, in transformers' DINOv3 folder format.

Renders of the task (`renders.render`: both views, many layouts, expert and random motion) go through deltatok's
pretraining (`deltatok.pretrain`: masked image modelling, plus the dense objective on MuJoCo's segmentation when
`pretrain.dense_classes` > 0). The folder it writes loads as any DINOv3 does: `BackboneConfig(model=<folder>,
random_init=False)`.
"""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from deltatok.data import PairConfig
from deltatok.pretrain import PretrainConfig, demo_backbone
from deltatok.pretrain import pretrain as pretrain_vit
from deltawam_envs.pickplace import SEGMENTS

from deltawam.renders import RenderFrames, render


def task_recipe() -> PretrainConfig:
    """The built-in task's recipe: the demo backbone's size at 96 px, masked image modelling with the dense
    segmentation objective (README: the probe table measures both against random init)."""
    return PretrainConfig(data=PairConfig(resolution=96, flip=False), backbone=demo_backbone(), steps=2500,
                          batch_size=32, dense_classes=len(SEGMENTS) - 1, dense_weight=100.0, num_workers=0,
                          save_every=500, out="runs/backbone")  # fmt: skip


@dataclass
class BackboneStageConfig:
    pretrain: PretrainConfig = field(default_factory=task_recipe)
    """the pretraining recipe (deltatok's `PretrainConfig`; its `data.resolution` is the renders')"""
    episodes: int = 150
    """exploring episodes rendered (seeds from `seed`)"""
    seed: int = 500_000
    """first render seed: apart from the demonstrations' (0 ...) and the evaluation's"""
    every: int = 2
    """keep every n-th control step"""
    random_prob: float = 0.05
    """`ExploringExpert`'s chance per step of starting a random-motion segment"""

    @classmethod
    def tiny(cls) -> "BackboneStageConfig":
        recipe = dataclasses.replace(task_recipe(), data=PairConfig(resolution=32, flip=False), steps=30,
                                     batch_size=4, warmup_steps=3, save_every=15)  # fmt: skip
        return cls(pretrain=recipe, episodes=2, every=6)


def pretrain_backbone(config: BackboneStageConfig) -> Path:
    """Renders, pretrains, and returns the DINOv3 folder (`<pretrain.out>/model`)."""
    p = config.pretrain
    renders = render(p.data.resolution, config.episodes, config.seed, config.every, config.random_prob)
    print(f"[pretrain-backbone] {len(renders)} render steps x {renders.frames.shape[1]} views")
    return pretrain_vit(p, RenderFrames(renders, p.steps * p.batch_size))
