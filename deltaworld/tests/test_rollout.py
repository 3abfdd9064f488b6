"""Rollouts: incremental keys/values equal a from-scratch forward, history computed once, metrics vs copy-last."""

import json

import pytest
import torch
from conftest import randomise
from deltatok.configuration_deltatok import RGBHeadConfig
from deltatok.modeling_rgb_head import RGBHead
from deltaworld.configuration_deltaworld import DeltaWorldConfig
from deltaworld.metrics import ForecastMetrics, RGBMetrics, write_metrics
from deltaworld.modeling_deltaworld import DeltaWorld
from deltaworld.predictor import Predictor
from deltaworld.rollout import decode_rollout, rollout

from deltatok import DeltaTok, DeltaTokConfig

B, T, V, K, L = 2, 3, 2, 4, 3


def inputs(config, seed=0):
    g = torch.Generator().manual_seed(seed)
    tokens = torch.randn(B, T, V, config.token_dim, generator=g)
    times = torch.arange(T + L).float().expand(B, -1) * 0.1 + torch.rand(B, 1, generator=g)
    noise = torch.randn(B, L, K, config.hidden_size, generator=g) * 0.02
    return tokens, times[:, :T], times[:, T:], noise


def test_rollout_equals_recomputing_the_whole_history_each_step():
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    tokens, times, future, noise = inputs(model.config)
    out = rollout(model, tokens, times, future, K, noise_blkh=noise)
    assert out.shape == (B, K, L, V, model.config.token_dim)
    with torch.no_grad():
        for k in range(K):  # sample k alone: keys = context + its own predictions so far, recomputed every step
            seq, seq_times = tokens, times
            for i in range(L):
                history = model.history(seq, seq_times)
                step = model.predict(history, noise[:, i, k][:, None], future[:, i : i + 1], torch.tensor([T + i]), V)
                torch.testing.assert_close(out[:, k, i], step[:, 0], atol=1e-5, rtol=1e-5)
                seq = torch.cat([seq, step], dim=1)
                seq_times = torch.cat([seq_times, future[:, i : i + 1]], dim=1)
    assert (out[:, 0] - out[:, 1]).abs().max() > 1e-4  # different noise, different futures


def test_history_keys_values_computed_once(monkeypatch):
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    tokens, times, future, _ = inputs(model.config)
    calls = []
    original = Predictor.history

    def counting(self, kv, t, frames):
        calls.append(kv.shape[:2])
        return original(self, kv, t, frames)

    monkeypatch.setattr(Predictor, "history", counting)
    rollout(model, tokens, times, future, K)
    # Context once on the B clips (not per sample, not per step), then only the V new tokens of each step.
    assert calls == [torch.Size([B, T * V])] + [torch.Size([B * K, V])] * L


def test_bad_timestamps_fail_with_a_message():
    model = DeltaWorld(DeltaWorldConfig.tiny())
    tokens, times, future, _ = inputs(model.config)
    with pytest.raises(ValueError, match="must increase strictly"):
        rollout(model, tokens, times.flip(1), future, K)
    with pytest.raises(ValueError, match="must increase strictly"):
        rollout(model, tokens, times, future - 10, K)


def test_decoded_rollout_and_metrics_against_copy_last(tmp_path):
    torch.manual_seed(0)
    tok = DeltaTok(DeltaTokConfig.tiny()).eval()
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    tokens, times, future, _ = inputs(model.config)
    start = torch.randn(B, V, 16, 64)
    with torch.no_grad():
        pred = rollout(model, tokens, times, future, K)
        maps = decode_rollout(tok, pred, start)
        one = tok.detokenize(pred[:, 1], start)  # sample 1 decoded on its own
    assert maps.shape == (B, K, L, V, 16, 64)
    torch.testing.assert_close(maps[:, 1], one)

    # Metrics on known features: sample 2 is the truth, so best-of-K is perfect and beats copy-last.
    target = torch.randn(B, L, V, 16, 64)
    fake = torch.randn(B, K, L, V, 16, 64)
    fake[:, 2] = target
    metrics = ForecastMetrics()
    metrics.update(fake, target, torch.randn(B, V, 16, 64), oracle_blvnd=target + 0.1)
    summary = metrics.summary()
    torch.testing.assert_close(torch.tensor(summary["mse"]["decoded_gt_tokens"]), torch.full((L,), 0.01))
    assert summary["mse"]["best_of_k"] == [0.0] * L
    assert all(c > 0.99 for c in summary["cosine"]["best_of_k"])
    assert summary["beats_copy_last"]["mse_best_of_k"]
    mean = fake.mean(1)
    torch.testing.assert_close(
        torch.tensor(summary["mse"]["mean_of_k"]), (mean - target).pow(2).mean(dim=(0, 2, 3, 4)), atol=1e-5, rtol=1e-5
    )
    # Another clip's decoded tokens, given for one batch of two: averaged over the clips that had them only.
    metrics.update(fake, target, torch.randn(B, V, 16, 64), oracle_blvnd=target, other_blvnd=target + 0.2)
    summary = metrics.summary()
    assert summary["num_clips"] == 2 * B
    torch.testing.assert_close(torch.tensor(summary["mse"]["decoded_other_clip_tokens"]), torch.full((L,), 0.04))
    torch.testing.assert_close(torch.tensor(summary["mse"]["decoded_gt_tokens"]), torch.full((L,), 0.005))
    assert summary["beats_other_clip_tokens"]["mse_best_of_k"]
    json_path, png_path = write_metrics(summary, tmp_path)
    assert json.loads(json_path.read_text())["horizon"] == [1, 2, 3]
    assert png_path.stat().st_size > 10_000


def test_a_margin_inside_the_noise_beats_nothing():
    """The beats/reads flags need the paired difference beyond two standard errors at every horizon; the
    difference is taken over the clips both methods were scored on."""
    g = torch.Generator().manual_seed(0)
    n, n_feat = 64, (V, 4, 8)
    target = torch.randn(n, L, *n_feat, generator=g)
    last = torch.randn(n, *n_feat, generator=g)
    # near a tie: the truth mirrored about another clip's last map, 2% closer, errs 4% less than copying it would
    ties = (target + 0.98 * (target - last.roll(1, 0)[:, None]))[:, None]
    close = target[:, None] + 0.1 * torch.randn(n, 1, L, *n_feat, generator=g)

    def scored(pred_bklvnd: torch.Tensor) -> dict:
        metrics = ForecastMetrics()
        for i, clips in enumerate(torch.arange(n).chunk(2)):
            other = target[clips] + 0.5 if i == 0 else None  # this control scored on the first batch only
            metrics.update(pred_bklvnd[clips], target[clips], last[clips], other_blvnd=other)
        return metrics.summary()

    tie, good = scored(ties), scored(close)  # the tie: ahead at every horizon, at one inside its error bar
    d = tie["differences"]["mse: copy_last - mean_of_k"]
    assert all(m > 0 for m in d["mean"]) and any(m < 2 * s for m, s in zip(d["mean"], d["se"], strict=True))
    assert not tie["beats_copy_last"]["mse_mean_of_k"] and good["beats_copy_last"]["mse_mean_of_k"]
    # another clip's tokens, decoded: 0.5 off everywhere (0.25) against the forecast's 0.01, on the first 32 clips
    d = good["differences"]["mse: decoded_other_clip_tokens - best_of_k"]
    assert d["clips"] == n // 2 and good["beats_other_clip_tokens"]["mse_best_of_k"]
    torch.testing.assert_close(torch.tensor(d["mean"]), torch.full((L,), 0.24), atol=2e-3, rtol=0)


def test_pictures_beat_copy_last_by_more_psnr_beyond_the_noise():
    """PSNR is higher for better: a forecast drawn as the truth is drawn beats copying the last frame (about 3 dB:
    one draw of noise against two), not copying a last frame that is the scene itself, and one clip proves
    nothing."""
    g = torch.Generator().manual_seed(0)
    head = RGBHead(RGBHeadConfig.tiny()).use_backbone_norm(torch.ones(64), torch.zeros(64)).eval()
    n = 24
    target = torch.randn(n, 1, 1, 16, 64, generator=g).expand(n, L, 1, 16, 64)  # a still scene, one view
    with torch.no_grad():
        drawn = head.decode(target)  # (n, L, 1, 3, 64, 64)

    def noisy(pictures: torch.Tensor) -> torch.Tensor:
        return (pictures.int() + torch.randint(-20, 21, pictures.shape, generator=g)).clamp(0, 255).to(torch.uint8)

    frames = noisy(drawn[:, :1]).expand_as(drawn)  # what the camera saw, the same at every step

    def scored(pred_bklvnd: torch.Tensor, last: torch.Tensor, clips: int = n) -> dict:
        metrics = RGBMetrics(head)
        metrics.update(pred_bklvnd[:clips], target[:clips], frames[:clips], last[:clips], (4, 4))
        return metrics.summary()

    good = torch.stack([target, torch.randn(n, L, 1, 16, 64, generator=g)], dim=1)  # the truth among 2 samples
    summary = scored(good, last=noisy(drawn[:, 0]))
    d = summary["differences"]["psnr: best_of_k - copy_last"]
    assert summary["beats_copy_last"]["best_of_k"] and all(2 < m < 4 for m in d["mean"]), d
    one = scored(good, last=noisy(drawn[:, 0]), clips=1)
    assert not one["beats_copy_last"]["best_of_k"] and one["differences"]["psnr: best_of_k - copy_last"]["se"] is None
    json.loads(json.dumps(one), parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))
    behind = scored(good, last=frames[:, 0])  # copying the still scene's own frame: exact
    assert not behind["beats_copy_last"]["best_of_k"] and not behind["beats_copy_last"]["mean_of_k"]
    assert all(m < 0 for m in behind["differences"]["psnr: best_of_k - copy_last"]["mean"])
