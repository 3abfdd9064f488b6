"""The frozen DINOv3 ViT (transformers' public `DINOv3ViTModel`): uint8 RGB in, patch features out. transformers is
imported where a ViT is built (seconds of import), so that what only reads tokens (DeltaWorld, its benchmark
processes, `--help`) never pays for it."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import nn

from deltatok.configuration_deltatok import BackboneConfig

if TYPE_CHECKING:
    from transformers import DINOv3ViTConfig, DINOv3ViTModel

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

GATED_HELP = (
    "DINOv3 weights are gated on the Hugging Face Hub: accept the licence at "
    "https://huggingface.co/{model} while logged in, then `hf auth login` (or set HF_TOKEN) on a machine with access; "
    "or download the repo once and pass its local folder instead of the hub id."
)


def normalise(images_b3hw: torch.Tensor) -> torch.Tensor:
    """uint8 RGB -> the float pixels DINOv3 was trained on (ImageNet mean and std)."""
    mean = torch.tensor(IMAGENET_MEAN, device=images_b3hw.device).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=images_b3hw.device).view(3, 1, 1)
    return (images_b3hw.float() / 255.0 - mean) / std


def vit_config(config: BackboneConfig) -> DINOv3ViTConfig:
    """The DINOv3 architecture at `config`'s size: what `random_init` builds and `deltatok pretrain-backbone` trains."""
    from transformers import DINOv3ViTConfig

    return DINOv3ViTConfig(
        hidden_size=config.hidden_size,
        num_hidden_layers=config.num_layers,
        num_attention_heads=config.num_heads,
        intermediate_size=config.intermediate_size,
        num_register_tokens=config.num_register_tokens,
        patch_size=config.patch_size,
    )


def random_vit(config: BackboneConfig) -> DINOv3ViTModel:
    """The architecture with weights drawn from `config.init_seed`, the same on every run."""
    from transformers import DINOv3ViTModel

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.init_seed)
        return DINOv3ViTModel(vit_config(config))


class DinoBackbone(nn.Module):
    """Frozen feature extractor. `forward(images)` maps uint8 RGB (..., 3, H, W) to (..., N, D): the last hidden state
    (after DINOv3's final LayerNorm) without the CLS and register tokens, N = (H / 16) * (W / 16), in float32."""

    def __init__(self, vit: DINOv3ViTModel, bf16: bool = False, max_batch: int = 64):
        super().__init__()
        self.vit = vit.eval().requires_grad_(False)
        self.bf16, self.max_batch = bf16, max_batch
        self.patch_size = int(vit.config.patch_size)
        self.hidden_size = int(vit.config.hidden_size)
        self.num_prefix_tokens = 1 + int(vit.config.num_register_tokens)
        self.register_buffer("anchor", torch.zeros(()), persistent=False)  # follows .to(device): where inputs go
        self._black: dict[tuple[int, int, str], torch.Tensor] = {}

    @classmethod
    def from_config(cls, config: BackboneConfig) -> DinoBackbone:
        vit = random_vit(config) if config.random_init else load_vit(config.model)
        return cls(vit, config.bf16, config.max_batch)

    def train(self, mode: bool = True) -> DinoBackbone:
        return super().train(False)  # frozen: never leave eval mode (no RoPE augmentation, no dropout)

    def grid(self, height: int, width: int) -> tuple[int, int]:
        p = self.patch_size
        if height % p or width % p:
            raise ValueError(
                f"image {height}x{width} is not a multiple of the patch size {p}: resize or crop to e.g. "
                f"{height // p * p}x{width // p * p}"
            )
        return height // p, width // p

    def autocast(self, device: torch.device) -> contextlib.AbstractContextManager:
        return torch.autocast(device.type, dtype=torch.bfloat16) if self.bf16 else contextlib.nullcontext()

    @torch.no_grad()
    def forward(self, images: torch.Tensor) -> torch.Tensor:
        assert images.dtype == torch.uint8, f"images must be uint8 RGB, got {images.dtype}"
        assert images.dim() >= 3 and images.shape[-3] == 3, f"images must be (..., 3, H, W), got {tuple(images.shape)}"
        *lead, _, h, w = images.shape
        self.grid(h, w)
        flat = images.reshape(-1, 3, h, w)
        out = [self._features(chunk) for chunk in flat.split(self.max_batch)]
        return torch.cat(out).reshape(*lead, -1, self.hidden_size)

    def _features(self, images_b3hw: torch.Tensor) -> torch.Tensor:
        pixels = normalise(images_b3hw.to(self.anchor.device))
        with self.autocast(pixels.device):
            hidden = self.vit(pixel_values=pixels).last_hidden_state
        return hidden[:, self.num_prefix_tokens :].float()

    def black(self, height: int, width: int) -> torch.Tensor:
        """Features (N, D) of an all-black RGB frame (the reference of token 0), computed once per resolution."""
        key = (height, width, str(self.anchor.device))
        if key not in self._black:
            self._black[key] = self(torch.zeros(1, 3, height, width, dtype=torch.uint8, device=self.anchor.device))[0]
        return self._black[key]


def require_folder(model: str) -> None:
    """Refuse a `model` that names a local path (not a hub id, 'org/name') where no folder is."""
    local = model.startswith(("/", ".", "~")) or model.count("/") > 1
    if local and not Path(model).expanduser().is_dir():
        raise FileNotFoundError(f"no DINOv3 folder at '{model}': pass a folder holding config.json and "
                                "model.safetensors, or a hub id (org/name)")  # fmt: skip


def load_vit(model: str) -> DINOv3ViTModel:
    """DINOv3 weights from a local folder, the local hub cache, or the hub; a clear error when none can be had."""
    from transformers import DINOv3ViTModel

    require_folder(model)
    folder = Path(model).expanduser()  # transformers does not expand ~
    try:
        return DINOv3ViTModel.from_pretrained(str(folder) if folder.is_dir() else model)
    except OSError as err:
        if folder.is_dir():
            raise
        # 'runs/backbone' reads as a hub id too: say that it is not a folder here either, for a mistyped path
        raise OSError(
            f"could not load DINOv3 '{model}' ({err.__class__.__name__}) from the hub, and {Path.cwd()} holds no "
            f"folder '{model}'. " + GATED_HELP.format(model=model)
        ) from err
