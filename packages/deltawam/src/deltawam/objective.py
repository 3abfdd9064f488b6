"""Stage 2's training objective (DESIGN.md section 2): a batch's tokens, K futures from one batched DeltaWorld rollout,
the branch that conditions the Action DiT, and its flow-matching loss. `TrainingObjective` is a mixin of `DeltaWAM`
(as transformers' GenerationMixin is of its models): the training half of the model, in a file of its own."""

import warnings
from collections.abc import Mapping
from typing import Any

import torch


def branch_errors(branches_bklvd: torch.Tensor, truth_blvd: torch.Tensor, real_bl: torch.Tensor) -> torch.Tensor:
    """(B, K): each branch's mean squared error against the true future tokens, over the real (unpadded) steps."""
    w = real_bl.float()[:, None, :, None, None]
    err = ((branches_bklvd.float() - truth_blvd[:, None].float()) ** 2 * w).sum((2, 3, 4))
    return err / (w.sum((2, 3, 4)) * branches_bklvd.shape[3] * branches_bklvd.shape[4]).clamp_min(1.0)


def choose_branches(err_bk: torch.Tensor, p_oracle: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per sample, the oracle branch (least error) with probability `p_oracle`, a uniformly drawn one otherwise:
    (the chosen index (B,), whether it was the oracle's (B,))."""
    b, k = err_bk.shape
    rand = torch.randint(0, k, (b,), device=err_bk.device)
    use_oracle = torch.rand(b, device=err_bk.device) < p_oracle
    return torch.where(use_oracle, err_bk.argmin(dim=1), rand), use_oracle


class TrainingObjective:
    """`batch_tokens(batch)` and `loss(batch)` (DeltaWAM's `forward`)."""

    def batch_tokens(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(anchor maps (B, V, N, D), context tokens (B, C, V, D), true future tokens (B, L, V, D)) of a batch in
        either form: frames, or cached features + tokens."""
        c = self.config
        if "frames_tv3hw" in batch:
            frames = batch["frames_tv3hw"].to(self.device)
            if frames.shape[1] < c.context + c.max_future_steps:
                raise ValueError(
                    f"{frames.shape[1]} frames per sample, need context {c.context} + future {c.max_future_steps}"
                )
            feats = self.features(frames)
            context = self.context_tokens(feats[:, : c.context])
            future = self.tokenize(feats[:, c.context - 1 : -1], feats[:, c.context :])
            return feats[:, c.context - 1], context, future[:, : c.max_future_steps]
        if "tokens_tvd" not in batch or "features_vnd" not in batch:
            raise KeyError(f"a batch needs frames_tv3hw, or features_vnd + tokens_tvd; got {sorted(batch)}")
        tokens = batch["tokens_tvd"].to(self.device).float()
        context = tokens[:, : c.context].clone()
        if "black_token_vd" in batch:  # g(black, first context frame): the clip convention DeltaWorld trains with
            context[:, 0] = batch["black_token_vd"].to(self.device).float()
        else:
            warn_once(
                "cached batch without black_token_vd: context token 0 is g(frame - stride, frame), not "
                "g(black, frame) as at inference; add black_token_vd to the cache"
            )
        future = tokens[:, c.context : c.context + c.max_future_steps]
        return batch["features_vnd"].to(self.device).float(), context, future

    def loss(
        self, batch: Mapping[str, Any], num_rollouts: int = 8, p_oracle: float = 0.5, reduction: str = "mean"
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """K = `num_rollouts` futures from one batched rollout; per sample the branch of `choose_branches`; the DiT's
        flow-matching loss on the normalised chunk, given that branch, over the real steps (`action_is_pad` masks
        the rest). `reduction`: "mean" (a scalar) or "none" (per sample, (B,); its mean is the "mean" loss)."""
        if reduction not in ("mean", "none"):
            raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
        c = self.config
        anchor, context, true_future = self.batch_tokens(batch)
        b = anchor.shape[0]
        instructions = list(batch["instruction"])
        if len(instructions) != b:
            raise ValueError(f"{len(instructions)} instructions for a batch of {b}")
        text = self.encode_text(instructions)
        metrics: dict[str, float] = {}
        future = None
        if self.uses_future:
            times = batch["times_t"].to(self.device).float()
            ctx_times, fut_times = times[:, : c.context], times[:, c.context : c.context + c.max_future_steps]
            branches = self.rollout(context, ctx_times, fut_times, text, num_rollouts)  # (B, K, L, V, D)
            pad = batch.get("frame_is_pad")
            real = torch.ones(b, true_future.shape[1], dtype=torch.bool, device=self.device)
            if pad is not None:
                real = ~pad[:, c.context : c.context + c.max_future_steps].to(self.device)
            err = branch_errors(branches, true_future, real)
            choice, use_oracle = choose_branches(err, p_oracle)
            future = branches[torch.arange(b, device=self.device), choice]
            metrics |= {
                "oracle_mse": err.min(1).values.mean().item(),
                "branch_mse": err.mean().item(),
                "chosen_mse": err.gather(1, choice[:, None]).mean().item(),
                "oracle_share": use_oracle.float().mean().item(),
            }
        history = self.normalize_actions(batch["history_ka"])
        history_mask = ~batch["history_is_pad"].to(self.device)
        memory = self.memory(
            anchor, future, self.normalize_state(batch["state"]), history, text, history_mask=history_mask
        )
        actions = self.normalize_actions(batch["actions_ha"])
        action_mask = ~batch["action_is_pad"].to(self.device)
        per_sample = self.dit.loss(actions, memory, action_mask=action_mask, reduction="none")  # (B,)
        assert per_sample.shape == (b,), per_sample.shape
        loss = per_sample.mean()
        metrics["flow_loss"] = loss.item()
        return (loss if reduction == "mean" else per_sample), metrics


_warned: set[str] = set()


def warn_once(message: str) -> None:
    if message not in _warned:
        _warned.add(message)
        warnings.warn(message, stacklevel=3)
