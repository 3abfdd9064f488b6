"""Flow matching with s = 1 as noise (DESIGN.md section 3; SD3, openpi's code, Fast-WAM use the same convention).

    a_s = (1 - s) a + s eps,   target v = eps - a,   a_hat = a_s - s v,   eps_hat = a_s + (1 - s) v.

Sampling starts from eps at s = 1 and takes Euler steps a <- a + (s_next - s) v down to s = 0 on a uniform grid that
can be shifted towards the noisy end, s' = shift * s / (1 + (shift - 1) s).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from .configuration_action_dit import FlowConfig

# Normaliser of the Gaussian bump exp(-2 (s - 1/2)^2) over s in [0, 1], so that its mean under uniform s is 1.
_BUMP_Z = math.sqrt(math.pi / 2) * math.erf(0.5 * math.sqrt(2))


def interpolate(actions: Tensor, noise: Tensor, s: Tensor) -> Tensor:
    """a_s = (1 - s) a + s eps, with s of shape (B,)."""
    s = s.view(-1, *([1] * (actions.ndim - 1))).to(actions.dtype)
    return (1 - s) * actions + s * noise


def velocity_target(actions: Tensor, noise: Tensor) -> Tensor:
    """v = d a_s / d s = eps - a."""
    return noise - actions


def predict_actions(a_s: Tensor, v: Tensor, s: Tensor) -> Tensor:
    """a_hat = a_s - s v."""
    return a_s - s.view(-1, *([1] * (a_s.ndim - 1))).to(a_s.dtype) * v


def predict_noise(a_s: Tensor, v: Tensor, s: Tensor) -> Tensor:
    """eps_hat = a_s + (1 - s) v."""
    return a_s + (1 - s.view(-1, *([1] * (a_s.ndim - 1))).to(a_s.dtype)) * v


def shift_time(s: Tensor, shift: float) -> Tensor:
    """s' = shift * s / (1 + (shift - 1) s), a monotone map of [0, 1] onto itself; shift > 1 moves mass to noise."""
    if shift == 1.0:
        return s
    return shift * s / (1 + (shift - 1) * s)


def _uniform(batch: int, generator: torch.Generator | None, device: torch.device | str | None) -> Tensor:
    gen_device = generator.device if generator is not None else device
    return torch.rand(batch, generator=generator, device=gen_device).to(device)


def _beta(batch: int, a: float, b: float, generator: torch.Generator | None, device) -> Tensor:
    if b == 1.0:  # inverse CDF of Beta(a, 1): x = u^(1/a)
        return _uniform(batch, generator, device) ** (1.0 / a)
    if a == 1.0:  # Beta(1, b): x = 1 - u^(1/b)
        return 1 - _uniform(batch, generator, device) ** (1.0 / b)
    dist = torch.distributions.Beta(torch.tensor(float(a)), torch.tensor(float(b)))
    if generator is None:
        return dist.sample((batch,)).to(device)
    seed = int(torch.randint(0, 2**62, (1,), generator=generator, device=generator.device).item())
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return dist.sample((batch,)).to(device)


def sample_time(
    batch: int,
    cfg: FlowConfig,
    *,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Draws training flow times s (B,) in [0, 1] from ``cfg.time_sampling``, then rounds them up to the
    ``cfg.train_timesteps`` grid (1/N .. 1) when that is > 0."""
    law = cfg.time_sampling
    if law == "uniform":
        s = _uniform(batch, generator, device)
    elif law == "logit_normal":
        gen_device = generator.device if generator is not None else device
        z = torch.randn(batch, generator=generator, device=gen_device).to(device)
        s = torch.sigmoid(cfg.logit_mean + cfg.logit_std * z)
    elif law == "beta":
        s = cfg.s_min + (1 - cfg.s_min) * _beta(batch, cfg.beta_a, cfg.beta_b, generator, device)
    elif law == "shifted":
        s = shift_time(_uniform(batch, generator, device), cfg.shift)
    else:  # guarded by FlowConfig
        raise ValueError(f"unknown time sampling {law!r}")
    if cfg.train_timesteps > 0:
        n = cfg.train_timesteps
        s = torch.ceil(s * n).clamp(1, n) / n
    return s


def loss_weight(s: Tensor, cfg: FlowConfig) -> Tensor:
    """w(s) per sample; every weighting has mean 1 under uniform s, so the loss scale stays comparable."""
    if cfg.weighting == "uniform":
        return torch.ones_like(s)
    if cfg.weighting == "gaussian_bump":
        return torch.exp(-2 * (s - 0.5) ** 2) / _BUMP_Z
    if cfg.weighting == "logit_normal":
        sc = s.clamp(1e-5, 1 - 1e-5)
        z = (torch.log(sc / (1 - sc)) - cfg.logit_mean) / cfg.logit_std
        return torch.exp(-0.5 * z**2) / (cfg.logit_std * math.sqrt(2 * math.pi) * sc * (1 - sc))
    raise ValueError(f"unknown weighting {cfg.weighting!r}")


def sampling_grid(steps: int, shift: float = 1.0, device: torch.device | str | None = None) -> Tensor:
    """The ``steps + 1`` flow times of Euler sampling, from 1 (noise) down to 0 (actions)."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    u = torch.linspace(1.0, 0.0, steps + 1, device=device, dtype=torch.float32)
    return shift_time(u, shift)


def euler_sample(velocity: Callable[[Tensor, Tensor, int], Tensor], noise: Tensor, grid: Tensor) -> Tensor:
    """Integrates da/ds = v(a, s) from ``grid[0]`` (= 1, a = noise) to ``grid[-1]`` (= 0). ``velocity(a, s, k)`` takes
    the state, s of shape (B,) and the step index k; the state is kept in float32 whatever the network's dtype."""
    a = noise.float()
    batch = a.shape[0]
    for k in range(grid.numel() - 1):
        s, s_next = grid[k], grid[k + 1]
        v = velocity(a, s.expand(batch), k)
        a = a + (s_next - s) * v.float()
    return a
