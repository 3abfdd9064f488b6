import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # tests never reach the network, whatever the machine allows

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
import torch  # noqa: E402

FIXTURES = Path(__file__).resolve().parents[2] / ".." / "shared" / "fixtures" / "official"


@pytest.fixture(scope="session")
def official() -> Path:
    """The official reference data, read in place; the parity tests skip only where it is absent."""
    folder = FIXTURES.resolve()
    if not (folder / "official_layout.json").is_file():
        pytest.skip(f"official fixtures absent: {folder} not found")
    return folder


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture(scope="session")
def video_folder(tmp_path_factory) -> Path:
    from deltawam_common.synthetic import make_video_folder

    return make_video_folder(
        tmp_path_factory.mktemp("videos"), num_classes=2, per_class=1, num_frames=40, height=64, width=64
    )
