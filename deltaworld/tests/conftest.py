from pathlib import Path

import pytest
import torch
from deltaworld.configuration_deltaworld import DeltaWorldConfig
from deltaworld.modeling_deltaworld import DeltaWorld

OFFICIAL = Path(__file__).resolve().parents[3] / "shared" / "fixtures" / "official"  # ../shared beside the checkout


@pytest.fixture
def official_dir() -> Path:
    if not (OFFICIAL / "official_layout.json").is_file():
        pytest.skip(f"official fixtures absent ({OFFICIAL})")
    return OFFICIAL


@pytest.fixture(scope="session")
def text_encoder_dir(tmp_path_factory) -> Path:
    from deltaworld.language import build_tiny_text_encoder

    return build_tiny_text_encoder(tmp_path_factory.mktemp("t5"))


def randomise(model: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Every parameter off its init (zero-init layers included), so tests exercise all of them."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.1)
    return model


@pytest.fixture
def tiny_world() -> DeltaWorld:
    torch.manual_seed(0)
    return DeltaWorld(DeltaWorldConfig.tiny()).eval()


@pytest.fixture(scope="session")
def assets(tmp_path_factory, text_encoder_dir):
    """Tiny random backbone + tokenizer folders, a folder of generated videos and a 2-camera LeRobot dataset."""
    from deltawam_common.synthetic import make_video_folder
    from deltaworld.synthetic import make_lerobot_dataset, make_tiny_backbone, make_tiny_tokenizer

    root = tmp_path_factory.mktemp("assets")
    return {
        "backbone": make_tiny_backbone(root / "backbone"),
        "tokenizer": str(make_tiny_tokenizer(root / "tokenizer")),
        "text": str(text_encoder_dir),
        "videos": str(
            make_video_folder(root / "videos", num_classes=2, per_class=1, num_frames=30, height=64, width=96)
        ),
        "lerobot": str(make_lerobot_dataset(root / "robot", num_episodes=3, length=24)),
    }
