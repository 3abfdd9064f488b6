import dataclasses
import math

import pytest
import torch
from action_dit import ActionDiT, FlowConfig
from action_dit import flow_matching as fm
from adit_helpers import make_memory, randomize_


def ks_distance(samples: torch.Tensor, cdf) -> float:
    x, _ = torch.sort(samples.double())
    n = x.numel()
    f = cdf(x)
    i = torch.arange(1, n + 1, dtype=torch.float64)
    return float(torch.maximum(i / n - f, f - (i - 1) / n).max())


def test_identities():
    g = torch.Generator().manual_seed(0)
    a, eps, s = torch.randn(5, 16, 7, generator=g), torch.randn(5, 16, 7, generator=g), torch.rand(5, generator=g)
    a_s = fm.interpolate(a, eps, s)
    torch.testing.assert_close(a_s[0], (1 - s[0]) * a[0] + s[0] * eps[0])
    v = fm.velocity_target(a, eps)
    torch.testing.assert_close(fm.predict_actions(a_s, v, s), a, atol=1e-6, rtol=0)
    torch.testing.assert_close(fm.predict_noise(a_s, v, s), eps, atol=1e-6, rtol=0)
    torch.testing.assert_close(fm.interpolate(a, eps, torch.ones(5)), eps)  # s = 1 is noise
    torch.testing.assert_close(fm.interpolate(a, eps, torch.zeros(5)), a)


@pytest.mark.parametrize("shift", [1.0, 5.0])
def test_euler_on_the_exact_field_recovers_the_data(shift):
    # data = a single chunk a0: the exact velocity at (x, s) is (x - a0) / s, and Euler is exact on straight paths
    a0 = torch.randn(3, 16, 7)
    noise = torch.randn(3, 16, 7)
    grid = fm.sampling_grid(10, shift)
    assert grid[0] == 1 and grid[-1] == 0 and (grid[1:] < grid[:-1]).all() and grid.numel() == 11
    out = fm.euler_sample(lambda x, s, k: (x - a0) / s.view(-1, 1, 1), noise, grid)
    torch.testing.assert_close(out, a0, atol=1e-5, rtol=0)


def test_sampling_grid_shift():
    torch.testing.assert_close(fm.sampling_grid(4), torch.tensor([1.0, 0.75, 0.5, 0.25, 0.0]))
    g5 = fm.sampling_grid(10, 5.0)
    torch.testing.assert_close(g5[5], torch.tensor(5 * 0.5 / (1 + 4 * 0.5)))
    assert (g5[1:-1] > fm.sampling_grid(10)[1:-1]).all()  # shift > 1 spends steps near noise


N = 40000


@pytest.mark.parametrize(
    ("cfg", "cdf"),
    [
        (FlowConfig(time_sampling="uniform", train_timesteps=0), lambda x: x),
        (
            FlowConfig(time_sampling="logit_normal", logit_mean=0.5, logit_std=0.8, train_timesteps=0),
            lambda x: 0.5 * (1 + torch.erf((torch.log(x / (1 - x)) - 0.5) / (0.8 * math.sqrt(2)))),
        ),
        (  # pi0: s = 0.001 + 0.999 * Beta(1.5, 1), P(s <= x) = ((x - 0.001) / 0.999)^1.5
            FlowConfig(time_sampling="beta", train_timesteps=0),
            lambda x: ((x - 0.001) / 0.999).clamp(0, 1) ** 1.5,
        ),
        (  # inverse of s = 5u / (1 + 4u): u = s / (5 - 4s)
            FlowConfig(time_sampling="shifted", shift=5.0, train_timesteps=0),
            lambda x: x / (5 - 4 * x),
        ),
    ],
    ids=["uniform", "logit_normal", "beta", "shifted"],
)
def test_time_laws_match_their_distributions(cfg, cdf):
    s = fm.sample_time(N, cfg, generator=torch.Generator().manual_seed(0))
    assert s.shape == (N,) and s.min() >= 0 and s.max() <= 1
    assert ks_distance(s, cdf) < 1.63 / math.sqrt(N)  # Kolmogorov-Smirnov at the 1% level


def test_general_beta_and_reproducibility():
    cfg = FlowConfig(time_sampling="beta", beta_a=2.0, beta_b=3.0, s_min=0.0, train_timesteps=0)
    s1 = fm.sample_time(N, cfg, generator=torch.Generator().manual_seed(4))
    s2 = fm.sample_time(N, cfg, generator=torch.Generator().manual_seed(4))
    torch.testing.assert_close(s1, s2, rtol=0, atol=0)
    assert abs(s1.mean() - 0.4) < 0.005 and abs(s1.var() - 2 * 3 / (25 * 6)) < 0.002


def test_training_time_grid():
    cfg = FlowConfig(time_sampling="uniform", train_timesteps=1000)
    s = fm.sample_time(N, cfg, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(s * 1000, torch.round(s * 1000), atol=1e-3, rtol=0)
    assert s.min() >= 1e-3 and s.max() <= 1


@pytest.mark.parametrize("weighting", ["uniform", "gaussian_bump", "logit_normal"])
def test_weightings_have_mean_one(weighting):
    cfg = FlowConfig(weighting=weighting)
    s = (torch.arange(200000, dtype=torch.float64) + 0.5) / 200000
    assert abs(float(fm.loss_weight(s, cfg).mean()) - 1) < 1e-3
    if weighting == "gaussian_bump":
        w = fm.loss_weight(torch.tensor([0.0, 0.5, 1.0]), cfg)
        assert w[1] > w[0] and torch.isclose(w[0], w[2])


def test_loss_applies_weighting_and_action_mask(cfg):
    torch.manual_seed(0)
    flow = dataclasses.replace(cfg.flow, time_sampling="uniform", train_timesteps=0)
    model = randomize_(ActionDiT(dataclasses.replace(cfg, flow=flow))).eval()
    mem = make_memory(cfg, batch=4)
    a = torch.randn(4, cfg.horizon, cfg.action_dim)
    plain = model.loss(a, mem, generator=torch.Generator().manual_seed(3), reduction="none")
    assert plain.shape == (4,) and (plain > 0).all()
    model.config.flow.weighting = "gaussian_bump"
    bumped = model.loss(a, mem, generator=torch.Generator().manual_seed(3), reduction="none")
    s = fm.sample_time(4, model.config.flow, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(bumped, plain * fm.loss_weight(s, model.config.flow))
    model.config.flow.weighting = "uniform"
    torch.testing.assert_close(model.loss(a, mem, generator=torch.Generator().manual_seed(3)), plain.mean())
    # masking the second half of every chunk == averaging the squared error over the first half only
    mask = torch.zeros(4, cfg.horizon, dtype=torch.bool)
    mask[:, : cfg.horizon // 2] = True
    masked = model.loss(a, mem, generator=torch.Generator().manual_seed(3), action_mask=mask, reduction="none")
    g = torch.Generator().manual_seed(3)
    s = fm.sample_time(4, model.config.flow, generator=g)
    eps = torch.randn(a.shape, generator=g)
    v = model(fm.interpolate(a, eps, s), s, mem)
    err = (v - (eps - a)).pow(2).mean(-1)[:, : cfg.horizon // 2].mean(-1)
    torch.testing.assert_close(masked, err)


def test_flow_config_validation():
    with pytest.raises(ValueError, match="time_sampling"):
        FlowConfig(time_sampling="cosine")
    with pytest.raises(ValueError, match="weighting"):
        FlowConfig(weighting="snr")
