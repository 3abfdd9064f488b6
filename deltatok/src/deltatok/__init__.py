"""DeltaTok: frozen DINOv3 features and the tokenizer that turns each frame change into one token.

The names below are imported on first use (PEP 562), so that a command line built on `deltawam_common.commands` starts
without torch."""

from deltawam_common.exports import lazy_exports

__version__ = "0.1.0"
_EXPORTS = {
    "DINOV3_VITB16": "deltatok.configuration_deltatok",
    "BackboneConfig": "deltatok.configuration_deltatok",
    "DeltaTokConfig": "deltatok.configuration_deltatok",
    "RGBHeadConfig": "deltatok.configuration_deltatok",
    "RGBHead": "deltatok.modeling_rgb_head",
    "DeltaTok": "deltatok.modeling_deltatok",
    "DinoBackbone": "deltatok.backbone",
    "load_official": "deltatok.official",
    "load_tokenizer": "deltatok.official",
    "load_rgb_head": "deltatok.official",
    "read_official": "deltatok.official",
}
__all__, __getattr__ = lazy_exports(__name__, _EXPORTS)
