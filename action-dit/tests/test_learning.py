"""The proof that the loss and the sampler fit together: a tiny model learns a conditional, partly two-modal task.

Task: the memory is one token (m_x, m_y, bimodal). The chunk has H = 2 steps of a 2-D action.
- bimodal = 0: every step is m + N(0, 0.05^2)                          (the mean depends on the memory)
- bimodal = 1: every step is m + (k * 0.4, 0) + N(0, 0.05^2), k = +-1  (two modes; one k for the whole chunk)
After 300 AdamW steps (batch 128, about 10-20 s on one CPU thread), 10 Euler steps from the same model must give, for
memories it never saw:
- unimodal: mean within 0.05 of m, per-dimension std in [0.02, 0.09] (data: 0.05);
- bimodal: each mode holds 35-65 % of the samples, its mean within 0.07 of m_x +- 0.4, its x-std below 0.12 (data:
  0.05), at most 10 % of the samples fall between the modes (|a_x - m_x| < 0.2), y-mean within 0.05 of m_y, and the
  two steps of a chunk agree on the mode in at least 95 % of the samples.
"""

import torch
from action_dit import ActionDiT, ActionDiTConfig, FlowConfig, MemoryPartConfig

SPREAD, OFFSET = 0.05, 0.4


def make_batch(n: int, g: torch.Generator):
    m = torch.rand(n, 2, generator=g) - 0.5
    bimodal = (torch.rand(n, generator=g) < 0.5).float()
    k = torch.where(torch.rand(n, generator=g) < 0.5, -1.0, 1.0) * bimodal
    offset = torch.stack([k * OFFSET, torch.zeros(n)], dim=-1)
    actions = (m + offset)[:, None, :] + SPREAD * torch.randn(n, 2, 2, generator=g)
    return actions, {"ctx": torch.cat([m, bimodal[:, None]], dim=-1)[:, None, :]}


def train_tiny_model(steps: int = 300, batch: int = 128) -> ActionDiT:
    torch.manual_seed(0)
    cfg = ActionDiTConfig(
        horizon=2,
        action_dim=2,
        width=64,
        depth=2,
        num_heads=4,
        memory=[MemoryPartConfig("ctx", dim=3, max_tokens=1, norm=False)],
        flow=FlowConfig(time_sampling="uniform", train_timesteps=0, num_steps=10, sample_shift=1.0),
    )
    model = ActionDiT(cfg).train()
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=2e-3, total_steps=steps, pct_start=0.1)
    g = torch.Generator().manual_seed(0)
    for _ in range(steps):
        actions, memory = make_batch(batch, g)
        loss = model.loss(actions, memory, generator=g)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
    return model.eval()


def test_samples_match_the_data_statistics():
    model = train_tiny_model()
    for seed, (mx, my) in enumerate([(0.23, -0.11), (-0.31, 0.27), (0.02, 0.04)]):
        uni = model.sample({"ctx": torch.tensor([[[mx, my, 0.0]]])}, num_samples=500, generator=seed)[0]
        assert uni.shape == (500, 2, 2)
        mean_err = (uni.mean(dim=(0, 1)) - torch.tensor([mx, my])).abs().max()
        assert mean_err < 0.05, f"unimodal mean off by {mean_err:.3f} at m = {(mx, my)}"
        std = uni.reshape(-1, 2).std(dim=0)
        assert ((std > 0.02) & (std < 0.09)).all(), f"unimodal std {std.tolist()} at m = {(mx, my)}"

        bi = model.sample({"ctx": torch.tensor([[[mx, my, 1.0]]])}, num_samples=500, generator=100 + seed)[0]
        dx = bi[:, 0, 0] - mx
        upper = dx > 0
        frac = upper.float().mean()
        assert 0.35 < frac < 0.65, f"mode balance {frac:.2f} at m = {(mx, my)}"
        between = (dx.abs() < 0.2).float().mean()
        assert between < 0.10, f"{between:.2f} of the samples between the modes at m = {(mx, my)}"
        for mode, sign in ((upper, 1.0), (~upper, -1.0)):
            xs = bi[mode][..., 0]
            assert (xs.mean() - (mx + sign * OFFSET)).abs() < 0.07, f"mode {sign:+} mean {xs.mean():.3f}"
            assert xs.std() < 0.12, f"mode {sign:+} x-std {xs.std():.3f}"
        assert (bi[..., 1].mean() - my).abs() < 0.05
        agree = ((bi[:, 1, 0] - mx > 0) == upper).float().mean()
        assert agree > 0.95, f"the two steps of a chunk agree on the mode in only {agree:.2f}"
