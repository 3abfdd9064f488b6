"""`deltawam pretrain-backbone`: the built-in task's own frozen backbone, in transformers' DINOv3 folder format.

Renders of the task (`renders.render`: both views, many layouts, expert and random motion) go through deltatok's
pretraining (`deltatok.pretrain`: masked image modelling, plus the dense objective on MuJoCo's segmentation when
`pretrain.dense_classes` > 0). The folder it writes loads as any DINOv3 does: `BackboneConfig(model=<folder>,
random_init=False)`.
"""

from pathlib import Path

from deltatok.pretrain import pretrain as pretrain_vit

from deltawam.configs import BackboneStageConfig
from deltawam.renders import RenderFrames, render


def pretrain_backbone(config: BackboneStageConfig) -> Path:
    """Renders, pretrains, and returns the DINOv3 folder (`<pretrain.out>/model`)."""
    p = config.pretrain
    renders = render(p.data.resolution, config.episodes, config.seed, config.every, config.random_prob)
    print(f"[pretrain-backbone] {len(renders)} render steps x {renders.frames.shape[1]} views")
    return pretrain_vit(p, RenderFrames(renders, p.steps * p.batch_size))
