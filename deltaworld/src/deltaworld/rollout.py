"""Multi-sample rollouts (reference doc §2.4): the context's keys/values are computed once and shared by the K
sampled futures; each step adds only the keys/values of the tokens it predicted."""

from dataclasses import dataclass

import torch

from deltaworld.modeling_deltaworld import DeltaWorld
from deltaworld.predictor import History


def check_times(times_bt: torch.Tensor, what: str = "timestamps") -> None:
    """Timestamps are seconds and must increase strictly along each clip. Not checked while `torch.compile` traces
    (a compiled query, whose times come from its config): the check reads the device, which breaks the graph."""
    if torch.compiler.is_compiling():
        return
    if times_bt.shape[-1] > 1 and not bool((times_bt.diff(dim=-1) > 0).all()):
        bad = times_bt[(times_bt.diff(dim=-1) <= 0).any(dim=-1)][0].tolist()
        raise ValueError(f"{what} must increase strictly (seconds, one per frame), got {bad}: sort the frames by time")


@dataclass
class RolloutState:
    history: History  # (B * K) rows: K samples of each clip, one after another
    next_frame: int
    num_views: int
    num_samples: int
    modulation: torch.Tensor | None


def rollout_init(
    model: DeltaWorld,
    tokens_btvd: torch.Tensor,
    times_bt: torch.Tensor,
    num_samples: int,
    text: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> RolloutState:
    b, t, v, _ = tokens_btvd.shape
    check_times(times_bt, "context timestamps")
    history = model.history(tokens_btvd, times_bt).repeat_interleave(num_samples)
    modulation = model.modulation(text)
    if modulation is not None:
        modulation = modulation.repeat_interleave(num_samples, dim=0)
    return RolloutState(history, t, v, num_samples, modulation)


def rollout_step(
    model: DeltaWorld, state: RolloutState, time_b: torch.Tensor, noise_bkh: torch.Tensor | None = None
) -> torch.Tensor:
    """Predict the next frame of every sample at times (B,) and append it to the history: tokens (B, K, V, D)."""
    b = time_b.shape[0]
    k, v = state.num_samples, state.num_views
    if noise_bkh is None:
        noise_bkh = model.sample_noise(b, k, device=time_b.device)
    times = time_b.repeat_interleave(k)[:, None]  # (B*K, 1)
    frames = torch.tensor([state.next_frame], device=time_b.device)
    tokens = model.predict(state.history, noise_bkh.reshape(b * k, 1, -1), times, frames, v, state.modulation)
    new = model.history(tokens, times, first_frame=state.next_frame)  # keys/values of the V new tokens only
    state.history, state.next_frame = state.history.extend(new), state.next_frame + 1
    return tokens.view(b, k, v, -1)


@torch.no_grad()
def rollout(
    model: DeltaWorld,
    tokens_btvd: torch.Tensor,
    times_bt: torch.Tensor,
    future_times_bl: torch.Tensor,
    num_samples: int = 1,
    text: tuple[torch.Tensor, torch.Tensor] | None = None,
    noise_blkh: torch.Tensor | None = None,
) -> torch.Tensor:
    """Sample `num_samples` futures of L frames at `future_times` (B, L) after a context of delta tokens
    (B, T, V, D) at `times` (B, T): returns (B, K, L, V, D)."""
    check_times(torch.cat([times_bt, future_times_bl], dim=1), "context + future timestamps")
    state = rollout_init(model, tokens_btvd, times_bt, num_samples, text)
    steps = []
    for i in range(future_times_bl.shape[1]):
        noise = None if noise_blkh is None else noise_blkh[:, i]
        steps.append(rollout_step(model, state, future_times_bl[:, i], noise))
    return torch.stack(steps, dim=2)


def decode_rollout(tokenizer, tokens_bklvd: torch.Tensor, start_bvnd: torch.Tensor, grid_hw=None) -> torch.Tensor:
    """DINO maps (B, K, L, V, N, D) of sampled futures, decoded recurrently from the last context map (B, V, N, D)."""
    b, k, length, v, d = tokens_bklvd.shape
    start = start_bvnd.repeat_interleave(k, dim=0)
    maps = tokenizer.detokenize(tokens_bklvd.reshape(b * k, length, v, d), start, grid_hw)
    return maps.view(b, k, length, v, *maps.shape[-2:])
