import pytest
import torch
from action_dit import ActionDiT, tiny
from adit_helpers import randomize_

# The models here are tiny: one thread is faster than two, and avoids oversubscribing shared cores.
torch.set_num_threads(1)


@pytest.fixture
def cfg():
    return tiny()


@pytest.fixture
def model(cfg):
    torch.manual_seed(0)
    return randomize_(ActionDiT(cfg)).eval()
