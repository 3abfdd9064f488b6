"""Typed configurations of the DeltaWorld predictor and its text encoder, with the `paper` and `tiny` presets."""

from dataclasses import dataclass
from typing import Self

from deltatok.configuration_deltatok import JsonConfig

# The released checkpoints (hub ids): what a pipeline starts from unless told otherwise.
DELTATOK_KINETICS = "Amazon-FAR/deltatok-kinetics"
DELTAWORLD_KINETICS = "Amazon-FAR/deltaworld-kinetics"

T5_BASE = "google-t5/t5-base"


@dataclass
class DeltaWorldConfig(JsonConfig):
    """The predictor (reference doc §2.1) plus the DeltaWAM extensions (§4.1, §4.2).

    `token_dim` is the DeltaTok width (keys come from it, predictions go back to it); `hidden_size` is the predictor's
    own width (queries live in it). In the released model both are 768."""

    token_dim: int = 768
    hidden_size: int = 768
    num_layers: int = 12
    num_heads: int = 12
    mlp_ratio: int = 4
    layer_scale_init: float = 1e-5
    layer_norm_eps: float = 1e-5
    initializer_range: float = 0.02  # also the std of the Gaussian queries
    rope_rotated: int = 60  # per head: the first 60 dims rotate with time...
    rope_unrotated: int = 4  # ...the last 4 pass through
    rope_min_exp: float = -2.0  # inv_freq = 1 / 10^linspace(min_exp, max_exp, rope_rotated / 2)
    rope_max_exp: float = 2.0
    max_cameras: int = 4  # rows of the camera embedding (views 0..max_cameras-1)
    text_dim: int = 0  # width of the text encoder's tokens; 0 = no language conditioning

    @property
    def head_dim(self) -> int:
        return self.hidden_size // self.num_heads

    def __post_init__(self) -> None:
        if self.hidden_size % self.num_heads:
            raise ValueError(f"hidden_size {self.hidden_size} is not divisible by num_heads {self.num_heads}")
        if self.rope_rotated + self.rope_unrotated != self.head_dim or self.rope_rotated % 2:
            raise ValueError(
                f"rope_rotated {self.rope_rotated} + rope_unrotated {self.rope_unrotated} must equal head_dim "
                f"{self.head_dim}, with an even number of rotated dims"
            )

    @classmethod
    def paper(cls) -> Self:
        return cls(text_dim=768)

    @classmethod
    def kinetics(cls) -> Self:
        """The released `deltaworld-kinetics`: paper size, no language."""
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        """Width 128, 2 heads of 64 (60 + 4 RoPE dims as at full size), 2 blocks, over DeltaTokConfig.tiny() tokens."""
        return cls(token_dim=64, hidden_size=128, num_layers=2, num_heads=2, text_dim=32)


@dataclass
class TextEncoderConfig(JsonConfig):
    """Frozen T5 encoder: `model` is a hub id or a local folder holding the tokenizer and the encoder weights."""

    model: str = T5_BASE
    max_length: int = 64

    @classmethod
    def paper(cls) -> Self:
        return cls()
