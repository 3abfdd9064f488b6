"""Best-of-Many training (reference doc §2.2).

Per supervised step, K Gaussian queries (one noise per frame, shared by its views) are scored in a no-grad pass over
the same history, in chunks of candidates so that memory stays bounded; the candidate with the lowest Smooth-L1 to the
ground-truth token (averaged over channels and views) wins, and only the winner is re-run with gradients.
"""

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from deltaworld.modeling_deltaworld import DeltaWorld


@dataclass
class BomOutput:
    loss: torch.Tensor  # scalar, with grad
    winners_bl: torch.Tensor  # (B, T-1) index of the winning candidate per predicted frame
    scores_blk: torch.Tensor  # (B, T-1, K) Smooth-L1 of every candidate (no grad)


def smooth_l1(pred: torch.Tensor, target: torch.Tensor, beta: float) -> torch.Tensor:
    """Elementwise Smooth-L1 in float32, reduced over the trailing (V, D) axes: (..., V, D) -> (...)."""
    target = target.float().expand_as(pred)
    return F.smooth_l1_loss(pred.float(), target, beta=beta, reduction="none").mean(dim=(-2, -1))


@torch.no_grad()
def score_candidates(
    model: DeltaWorld,
    tokens_btvd: torch.Tensor,
    times_bt: torch.Tensor,
    noise_blkh: torch.Tensor,
    modulation: torch.Tensor | None,
    beta: float,
    chunk: int,
) -> torch.Tensor:
    """Smooth-L1 (B, T-1, K) of K candidate queries per predicted frame; the history is computed once and all
    candidates of a chunk go through one batched forward as extra queries (they never see each other)."""
    b, t, v, _ = tokens_btvd.shape
    k = noise_blkh.shape[2]
    history = model.history(tokens_btvd[:, :-1], times_bt[:, :-1])
    target = tokens_btvd[:, 1:, None]  # (B, T-1, 1, V, D)
    frames = torch.arange(1, t, device=tokens_btvd.device)
    scores = []
    for start in range(0, k, chunk):
        part = noise_blkh[:, :, start : start + chunk]  # (B, T-1, c, H)
        c = part.shape[2]
        pred = model.predict(
            history,
            part.reshape(b, (t - 1) * c, -1),
            times_bt[:, 1:].repeat_interleave(c, dim=1),
            frames.repeat_interleave(c),
            v,
            modulation,
        )
        scores.append(smooth_l1(pred.view(b, t - 1, c, v, -1), target, beta))
    return torch.cat(scores, dim=2)


def bom_loss(
    model: DeltaWorld,
    tokens_btvd: torch.Tensor,
    times_bt: torch.Tensor,
    text: tuple[torch.Tensor, torch.Tensor] | None = None,
    num_candidates: int = 256,
    chunk: int = 64,
    beta: float = 0.1,
    noise_blkh: torch.Tensor | None = None,
    net: torch.nn.Module | None = None,
    generator: torch.Generator | None = None,
) -> BomOutput:
    """Best-of-Many Smooth-L1 on a clip of delta tokens (B, T, V, D) at times (B, T) in seconds. `net` (default: the
    model) runs the winners' forward with gradients: pass the DDP-wrapped model so gradients are all-reduced."""
    b, t, _, _ = tokens_btvd.shape
    if noise_blkh is None:
        noise_blkh = model.sample_noise(b, t - 1, num_candidates, device=tokens_btvd.device, generator=generator)
    assert noise_blkh.shape[:2] == (b, t - 1), f"noise {tuple(noise_blkh.shape)} for {t - 1} predicted frames"
    with torch.no_grad():
        modulation = model.modulation(text)
    scores = score_candidates(model, tokens_btvd, times_bt, noise_blkh, modulation, beta, chunk)
    winners = scores.argmin(dim=2)  # (B, T-1)
    index = winners[:, :, None, None].expand(-1, -1, 1, noise_blkh.shape[-1])
    best_noise = noise_blkh.gather(2, index).squeeze(2)  # (B, T-1, H)
    pred = (net or model)(tokens_btvd, times_bt, best_noise, text)
    loss = smooth_l1(pred, tokens_btvd[:, 1:], beta).mean()
    return BomOutput(loss, winners, scores)
