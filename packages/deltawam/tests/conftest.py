"""What every deltawam test shares: one torch thread (on a shared 2-core machine more threads only spin against each
other), and the tiny random T5 built once per session into a test folder, never under the home directory."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # tests never reach the network, whatever the machine allows

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session", autouse=True)
def text_cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("DELTAWAM_CACHE", str(tmp_path_factory.mktemp("deltawam-cache")))
    yield
    mp.undo()
