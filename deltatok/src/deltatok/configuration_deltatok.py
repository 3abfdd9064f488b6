"""Typed configurations of the backbone and the tokenizer, with the presets used across the project."""

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

from deltawam_common.files import read_json

DINOV3_VITB16 = "facebook/dinov3-vitb16-pretrain-lvd1689m"


class JsonConfig:
    """Dataclass mixin: `to_dict` / `from_dict` that reject unknown keys, so a stale config.json fails loudly."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown fields {unknown}; known fields are {sorted(names)}")
        return cls(**data)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> Self:
        return cls.from_dict(read_json(path))


@dataclass
class BackboneConfig(JsonConfig):
    """The frozen DINOv3 ViT. `model` is a hub id or a local folder; `random_init` builds the architecture with random
    weights (tests, benchmarks) from the size fields below instead of loading anything."""

    model: str = DINOV3_VITB16
    random_init: bool = False
    init_seed: int = 0  # random_init weights are drawn from this seed, so every run gets the same backbone
    hidden_size: int = 768
    num_layers: int = 12
    num_heads: int = 12
    intermediate_size: int = 3072
    num_register_tokens: int = 4
    patch_size: int = 16
    bf16: bool = False  # bf16 autocast for the forward pass (about 2x on CPUs with AMX, and on GPUs)
    max_batch: int = 64  # frames per backbone call; larger inputs are split so memory stays bounded

    @classmethod
    def paper(cls) -> Self:
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        return cls(random_init=True, hidden_size=64, num_layers=2, num_heads=2, intermediate_size=128)

    @classmethod
    def of_folder(cls, folder: str | Path, **overrides: Any) -> Self:
        """Loading a local DINOv3 folder (transformers' config.json + model.safetensors), with the size fields read
        from its config.json, so that the widths other models are checked against are the folder's."""
        vit = json.loads((Path(folder) / "config.json").read_text())
        return cls(model=str(folder), random_init=False, hidden_size=vit["hidden_size"],
                   num_layers=vit["num_hidden_layers"], num_heads=vit["num_attention_heads"],
                   intermediate_size=vit["intermediate_size"], num_register_tokens=vit["num_register_tokens"],
                   patch_size=vit["patch_size"], **overrides)  # fmt: skip


@dataclass
class DeltaTokConfig(JsonConfig):
    """DeltaTok: encoder g(prev, cur) -> one token, decoder h(token, prev) -> cur (reference doc §1.2)."""

    hidden_size: int = 768
    num_heads: int = 12
    num_encoder_layers: int = 12
    num_decoder_layers: int = 12
    mlp_hidden: int = 2048  # SwiGLU width, 2/3 of DINOv3's 4x MLP
    layer_scale_init: float = 1e-5
    rope_theta: float = 100.0
    # DINOv3's RoPE coordinate augmentation, active in training mode only (transformers' DINOv3 defaults).
    rope_shift: float | None = None
    rope_jitter: float | None = None
    rope_rescale: float | None = 2.0
    layer_norm_eps: float = 1e-5
    initializer_range: float = 0.02

    @classmethod
    def paper(cls) -> Self:
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        # LayerScale 0.1, as the official tiny configuration: two blocks need no near-identity start to train stably.
        return cls(
            hidden_size=64,
            num_heads=2,
            num_encoder_layers=2,
            num_decoder_layers=2,
            mlp_hidden=128,
            layer_scale_init=0.1,
        )


@dataclass
class RGBHeadConfig(JsonConfig):
    """The DINO-to-RGB decoder (the official `RGBHead`, from RAE): a ViT from backbone features back to pixels, for
    looking at features and predicted futures. Trained on the square grid `image_size / patch_size`; other grids
    interpolate its position table."""

    in_size: int = 768  # the backbone's width
    hidden_size: int = 1152
    depth: int = 28
    num_heads: int = 16
    mlp_size: int = 4096
    patch_size: int = 16
    image_size: int = 512
    layer_norm_eps: float = 1e-12
    initializer_range: float = 0.02

    @classmethod
    def official(cls) -> Self:
        """`Amazon-FAR/rgb-head-imagenet`, for the DINOv3 ViT-B/16 backbone."""
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        """For `BackboneConfig.tiny()`: a CPU run of minutes."""
        return cls(in_size=64, hidden_size=64, depth=2, num_heads=2, mlp_size=160, image_size=64)
