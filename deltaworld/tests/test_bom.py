"""Best-of-Many: the winner is the argmin over candidates, chunking changes nothing, only the winner gets gradient."""

import torch
import torch.nn.functional as F
from conftest import randomise
from deltaworld.bom import bom_loss
from deltaworld.configuration_deltaworld import DeltaWorldConfig
from deltaworld.modeling_deltaworld import DeltaWorld

B, T, V, K = 2, 4, 2, 12


def setup(seed=0):
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()), seed)
    g = torch.Generator().manual_seed(seed)
    tokens = torch.randn(B, T, V, model.config.token_dim, generator=g)
    times = torch.cumsum(torch.rand(B, T, generator=g) * 0.3 + 0.04, dim=1)
    noise = torch.randn(B, T - 1, K, model.config.hidden_size, generator=g) * 0.5
    return model, tokens, times, noise


def test_winner_is_the_argmin_of_per_candidate_losses_and_chunking_is_exact():
    model, tokens, times, noise = setup()
    out = bom_loss(model, tokens, times, noise_blkh=noise, chunk=5)  # chunks of 5, 5, 2
    brute = torch.empty(B, T - 1, K)
    with torch.no_grad():
        for k in range(K):  # each candidate alone, through the plain teacher-forced forward
            pred = model(tokens, times, noise[:, :, k])
            brute[:, :, k] = F.smooth_l1_loss(pred, tokens[:, 1:], beta=0.1, reduction="none").mean(dim=(-2, -1))
    torch.testing.assert_close(out.scores_blk, brute, atol=1e-5, rtol=1e-5)
    assert torch.equal(out.winners_bl, brute.argmin(dim=2))
    assert len(out.winners_bl.unique()) > 1  # the test is not trivially satisfied by one index
    whole = bom_loss(model, tokens, times, noise_blkh=noise, chunk=K)
    assert torch.equal(whole.winners_bl, out.winners_bl)
    # The loss is the winner's Smooth-L1 averaged over views, channels, frames and clips.
    torch.testing.assert_close(out.loss, brute.amin(dim=2).mean(), atol=1e-5, rtol=1e-5)


def test_no_gradient_reaches_the_losing_candidates():
    model, tokens, times, noise = setup(1)
    noise.requires_grad_(True)
    out = bom_loss(model, tokens, times, noise_blkh=noise, chunk=4)
    out.loss.backward()
    per_candidate = noise.grad.abs().sum(-1)  # (B, T-1, K)
    winner = F.one_hot(out.winners_bl, K).bool()
    assert (per_candidate[winner] > 0).all()
    assert (per_candidate[~winner] == 0).all()
    # The parameters get exactly the gradient of the winners' plain loss: the scoring pass left no graph behind.
    grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    model.zero_grad()
    best = noise.detach().gather(2, out.winners_bl[..., None, None].expand(-1, -1, 1, noise.shape[-1])).squeeze(2)
    F.smooth_l1_loss(model(tokens, times, best), tokens[:, 1:], beta=0.1).backward()
    for n, p in model.named_parameters():
        if p.grad is not None:
            torch.testing.assert_close(grads[n], p.grad, atol=1e-6, rtol=1e-5)


def test_more_candidates_never_score_worse():
    model, tokens, times, noise = setup(2)
    few = bom_loss(model, tokens, times, noise_blkh=noise[:, :, :2])
    many = bom_loss(model, tokens, times, noise_blkh=noise)
    assert many.loss <= few.loss + 1e-6
