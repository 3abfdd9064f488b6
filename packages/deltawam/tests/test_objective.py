"""Stage 2's branch selection: the oracle is the branch nearest the true future over the real steps only, chosen with
probability p_oracle; otherwise every branch is equally likely."""

import torch
from deltawam.objective import branch_errors, choose_branches


def test_the_error_counts_only_real_steps():
    truth = torch.zeros(1, 3, 2, 4)  # (B, L, V, D)
    branches = torch.full((1, 2, 3, 2, 4), 0.5)  # branch 1: off by 0.5 everywhere
    branches[0, 0] = 0.0
    branches[0, 0, 2] = 100.0  # branch 0: exact on the two real steps, far off on the padded one
    real = torch.tensor([[True, True, False]])
    err = branch_errors(branches, truth, real)
    assert err.shape == (1, 2)
    torch.testing.assert_close(err, torch.tensor([[0.0, 0.25]]))
    assert branch_errors(branches, truth, torch.ones(1, 3, dtype=torch.bool))[0, 0] > 1000  # counted when real


def test_the_oracle_with_probability_p_else_a_uniform_branch():
    torch.manual_seed(0)
    err = torch.rand(20_000, 4)
    choice, oracle = choose_branches(err, p_oracle=1.0)
    assert oracle.all() and torch.equal(choice, err.argmin(1))
    choice, oracle = choose_branches(err, p_oracle=0.0)
    assert not oracle.any()
    share = torch.bincount(choice, minlength=4).float() / len(choice)
    torch.testing.assert_close(share, torch.full((4,), 0.25), atol=0.015, rtol=0)
    choice, oracle = choose_branches(err, p_oracle=0.5)
    assert abs(oracle.float().mean().item() - 0.5) < 0.015
    assert torch.equal(choice[oracle], err.argmin(1)[oracle])
