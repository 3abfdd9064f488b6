"""DeltaTok: frozen DINOv3 features and the tokenizer that turns each frame change into one token."""

from deltatok.backbone import DinoBackbone
from deltatok.configuration import DINOV3_VITB16, BackboneConfig, DeltaTokConfig
from deltatok.modeling_deltatok import DeltaTok
from deltatok.official import load_official, load_tokenizer, read_official

__version__ = "0.1.0"
__all__ = [
    "DINOV3_VITB16",
    "BackboneConfig",
    "DeltaTok",
    "DeltaTokConfig",
    "DinoBackbone",
    "load_official",
    "load_tokenizer",
    "read_official",
]
