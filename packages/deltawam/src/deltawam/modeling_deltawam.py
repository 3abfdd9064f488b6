"""`DeltaWAM`: the frozen DINOv3 backbone and DeltaTok tokenizer, DeltaWorld, and the Action DiT, composed.

Stage methods (each one step of the per-query pipeline, so that they can be timed one by one):

    features(frames)                        uint8 (B, T, V, 3, R, R) -> DINO maps (B, T, V, N, D)       backbone
    tokenize(prev, cur)                     maps (B, V, N, D) x 2 -> delta tokens (B, V, D)              encoder g
    context_tokens(features)                (B, C, V, N, D) -> (B, C, V, D), token 0 from the black frame
    rollout(tokens, times, future, text, K) (B, C, V, D) -> sampled futures (B, K, L, V, D)              DeltaWorld
    decode_future(tokens, start)            (B, L, V, D) + (B, V, N, D) -> maps (B, L, V, N, D)          decoder h
    memory(anchor, future, state, history)  -> the DiT's memory (a mapping of named parts)
    precompute(memory)                      -> MemoryCache (every block's K/V, once per query)
    sample(cache, steps, generator)         -> normalised chunk (B, H, A)                                Euler

Context convention (the one DeltaWorld is trained with): the C context frames at the stride are tokenised as a
clip, token 0 = g(black, first context frame), token i = g(frame i-1, frame i). Future token l = g(frame l-1, frame l)
with frame 0 = now. Padded frames (before an episode's start, after its end) repeat the edge frame.

Normalisation: the state by its mean and std, actions min-max to [-1, 1] (DESIGN.md section 2), from the dataset's
statistics, by LeRobot's normaliser steps, saved as LeRobot's processor files (`processing.Normalizer`).
"""

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from action_dit import ActionDiT, MemoryCache, MemoryPart
from deltatok.official import load_tokenizer
from deltaworld.pipeline import init_world
from deltaworld.rollout import rollout as world_rollout
from torch import nn

from deltatok import DinoBackbone
from deltawam.checkpoint import Checkpoints
from deltawam.configuration_deltawam import CONDITIONINGS, RUNTIME_FIELDS, WAMConfig
from deltawam.objective import TrainingObjective
from deltawam.parts import build_text_encoder, random_tokenizer
from deltawam.processing import Normalizer, fit_resolution


class DeltaWAM(nn.Module, TrainingObjective, Checkpoints):
    """The policy. `DeltaWAM(config)` builds every part from its source (hub ids, folders, or random weights);
    `DeltaWAM.from_pretrained(folder_or_hub_id)` loads a trained one."""

    config_class = WAMConfig

    def __init__(self, config: WAMConfig, *, load_world: bool = True, text_encoder: nn.Module | None = None):
        """`load_world=False` starts DeltaWorld from random weights (its trained ones are about to be loaded).
        `text_encoder` replaces the one `config.text` names (parameter counting without the download)."""
        super().__init__()
        self.config = config
        c = config
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(c.init_seed)
            self.backbone = DinoBackbone.from_config(c.backbone)
            # a tokenizer without a hub id (random, or read from a folder) is copied into every checkpoint
            self.tokenizer_is_local = not c.tokenizer or Path(c.tokenizer).expanduser().exists()
            if c.tokenizer:
                self.tokenizer = load_tokenizer(c.tokenizer)
                self.config = c = dataclasses.replace(c, tokenizer_config=self.tokenizer.config)
            else:
                self.tokenizer = random_tokenizer(c)
            torch.manual_seed(c.init_seed + 1)
            self.world = init_world(c.world if (c.world and load_world) else None, c.world_config)
            torch.manual_seed(c.init_seed + 2)
            self.dit = ActionDiT(c.dit_config())
        self.text = text_encoder if text_encoder is not None else build_text_encoder(c.text, c.world_config.text_dim)
        if self.text is not None and getattr(self.text, "dim", c.world_config.text_dim) != c.world_config.text_dim:
            raise ValueError(f"text encoder width {self.text.dim} != world_config.text_dim {c.world_config.text_dim}")
        self.history_gate = nn.Parameter(torch.tensor(float(c.history_gate_init)))
        self.normalizer = Normalizer(c.state_dim, c.action_dim)
        if self.backbone.hidden_size != c.tokenizer_config.hidden_size:
            raise ValueError(
                f"backbone width {self.backbone.hidden_size} != tokenizer width {c.tokenizer_config.hidden_size}"
            )
        if self.tokenizer.config.hidden_size != c.world_config.token_dim:
            raise ValueError(
                f"tokenizer width {self.tokenizer.config.hidden_size} != world token width "
                f"{c.world_config.token_dim}: pass the tokenizer the world model was trained with"
            )
        for frozen in (self.backbone, self.tokenizer, self.text):
            if frozen is not None:
                frozen.eval().requires_grad_(False)
        self.set_stage("policy")

    # -- stages and modes ----------------------------------------------------------------------------------------------
    def set_stage(self, stage: str) -> None:
        """Which parts train: "world" (stage 1: DeltaWorld) or "policy" (stage 2: the DiT and the history gate)."""
        if stage not in ("world", "policy"):
            raise ValueError(f"stage must be 'world' or 'policy', got {stage!r}")
        self.world.requires_grad_(stage == "world")
        self.dit.requires_grad_(stage == "policy")
        self.history_gate.requires_grad_(stage == "policy")
        self.stage = stage

    def train(self, mode: bool = True) -> "DeltaWAM":
        super().train(mode)
        for frozen in (self.backbone, self.tokenizer, self.text):
            if frozen is not None:
                frozen.eval()
        if self.stage == "policy":
            self.world.eval()  # frozen in stage 2
        return self

    def configure(self, **changes: Any) -> None:
        """Set runtime fields (conditioning, future_steps, flow_steps, execute, ensemble_decay, ensemble)."""
        bad = sorted(set(changes) - set(RUNTIME_FIELDS))
        if bad:
            raise ValueError(f"{bad} change the architecture; only {list(RUNTIME_FIELDS)} can be set on a built model")
        config = dataclasses.replace(self.config, **changes)
        parts = {p.name for p in self.dit.config.memory}
        if config.conditioning == "decoded_future_dino" and "future_dino" not in parts:
            raise ValueError(
                "this model's DiT has no decoded-future-DINO memory part: conditioning "
                "'decoded_future_dino' needs a policy trained with it (--model.conditioning)"
            )
        self.config = config

    @property
    def device(self) -> torch.device:
        return self.history_gate.device

    @property
    def uses_future(self) -> bool:
        return self.config.uses_future

    # -- normalisation -------------------------------------------------------------------------------------------------
    def normalize_state(self, state: torch.Tensor) -> torch.Tensor:
        return self.normalizer.normalize_state(state.to(self.device, torch.float32))

    def normalize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return self.normalizer.normalize_actions(actions.to(self.device, torch.float32))

    def unnormalize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return self.normalizer.unnormalize_actions(actions.to(self.device, torch.float32))

    def set_stats(self, stats: Mapping[str, Mapping[str, Any]]) -> None:
        self.normalizer.set_stats(stats)

    # -- stage methods ---------------------------------------------------------------------------------------------
    @torch.no_grad()
    def features(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 (..., 3, H, W) -> DINO maps (..., N, D); square frames of another size are resized to
        config.resolution first."""
        return self.backbone(fit_resolution(frames.to(self.device), self.config.resolution))

    @torch.no_grad()
    def tokenize(self, prev_features: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """g(prev, cur): maps (..., N, D) -> delta tokens (..., D)."""
        return self.tokenizer.encode(prev_features, features)

    def black(self) -> torch.Tensor:
        return self.backbone.black(self.config.resolution, self.config.resolution)

    @torch.no_grad()
    def context_tokens(self, features_bcvnd: torch.Tensor) -> torch.Tensor:
        """Tokens (B, C, V, D) of C context maps, as a clip: token 0 from the black frame."""
        return self.tokenizer.tokenize(features_bcvnd, self.black())

    def encode_text(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor] | None:
        if self.text is None:
            return None
        tokens, mask = self.text(list(instructions))
        return tokens.to(self.device), mask.to(self.device)

    @torch.no_grad()
    def rollout(
        self,
        context_tokens: torch.Tensor,
        times: torch.Tensor,
        future_times: torch.Tensor,
        text: tuple[torch.Tensor, torch.Tensor] | list[str] | None = None,
        num_samples: int = 1,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Sampled futures (B, K, L, V, D) after context tokens (B, C, V, D) at times (B, C) (seconds); the queries'
        noise (B, L, K, H) drawn from `generator`, or given."""
        b, _, v, d = context_tokens.shape
        length = future_times.shape[1]
        if length == 0:
            return context_tokens.new_zeros(b, num_samples, 0, v, d)
        if isinstance(text, list):
            text = self.encode_text(text)
        if self.world.language is None:
            text = None
        if noise is None:
            noise = self.world.sample_noise(b, length, num_samples, generator=generator)
        noise = noise.to(self.device)
        return world_rollout(
            self.world,
            context_tokens,
            times.to(self.device),
            future_times.to(self.device),
            num_samples,
            text,
            noise_blkh=noise,
        )

    @torch.no_grad()
    def decode_future(self, tokens_blvd: torch.Tensor, start_features_bvnd: torch.Tensor) -> torch.Tensor:
        """Future tokens decoded recurrently from the current maps: (B, L, V, N, D)."""
        return self.tokenizer.detokenize(tokens_blvd, start_features_bvnd)

    def memory(
        self,
        anchor_features: torch.Tensor,
        future_tokens: torch.Tensor | None = None,
        state: torch.Tensor | None = None,
        history: torch.Tensor | None = None,
        text: tuple[torch.Tensor, torch.Tensor] | None = None,
        *,
        history_mask: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor | MemoryPart]:
        """The DiT's memory. anchor (B, V, N, D) current maps; future tokens (B, L, V, D) (the first
        `config.future_steps` are used, per `config.conditioning`); state (B, S) and history (B, K, A) normalised,
        `history_mask` (B, K) True for real actions; text (tokens (B, S, E), mask (B, S))."""
        c = self.config
        b, v, n, _ = anchor_features.shape
        if v != c.num_views or n != c.num_patches:
            raise ValueError(
                f"anchor features {tuple(anchor_features.shape)}: expected (B, {c.num_views}, "
                f"{c.num_patches}, D) for cameras {c.cameras} at {c.resolution} px"
            )
        memory: dict[str, torch.Tensor | MemoryPart] = {"patches": anchor_features}
        if self.uses_future:
            if future_tokens is None:
                raise ValueError(f"conditioning {c.conditioning!r} with future_steps {c.future_steps} needs tokens")
            if future_tokens.shape[1] < c.future_steps:
                raise ValueError(f"{future_tokens.shape[1]} future tokens given, future_steps is {c.future_steps}")
            future = future_tokens[:, : c.future_steps]
            times = torch.tensor(c.future_times(c.future_steps), device=anchor_features.device)
            if c.conditioning == "delta_tokens":
                memory["summary"] = MemoryPart(future.transpose(1, 2), time=times.view(1, 1, -1))
            else:  # decoded_future_dino: the predicted tokens decoded into full maps
                maps = self.decode_future(future, anchor_features)  # (B, L, V, N, D)
                tokens = maps.permute(0, 2, 1, 3, 4).reshape(b, v, -1, maps.shape[-1])
                memory["future_dino"] = MemoryPart(tokens, time=times.repeat_interleave(n).view(1, 1, -1))
        if state is not None:
            memory["state"] = state.reshape(b, 1, -1).float()
        if history is not None and c.history:
            k = history.shape[1]
            times = torch.arange(-k, 0, device=history.device, dtype=torch.float32) / c.fps
            memory["actions"] = MemoryPart(
                history.float() * self.history_gate, time=times.view(1, -1), mask=history_mask
            )
        if text is not None and "text" in self.dit.memory_encoder.parts:
            memory["text"] = MemoryPart(text[0], mask=text[1])
        return memory

    def precompute(self, memory) -> MemoryCache:
        return self.dit.precompute(memory)

    @torch.no_grad()
    def sample(self, cache: MemoryCache, steps: int | None = None, generator=None, noise=None) -> torch.Tensor:
        """A normalised chunk (B, H, A): `steps` Euler steps (default config.flow_steps) from `noise` (B, H, A), or
        noise drawn from `generator`."""
        return self.dit.sample(cache=cache, steps=steps or self.config.flow_steps, generator=generator, noise=noise)

    # -- offline use ---------------------------------------------------------------------------------------------------
    @torch.no_grad()
    def predict(
        self,
        context_tokens: torch.Tensor,
        anchor_features: torch.Tensor,
        state: torch.Tensor,
        history: torch.Tensor,
        history_mask: torch.Tensor,
        instructions: list[str],
        generator: torch.Generator | int | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One query: raw state (B, S) and raw history (B, K, A) in; the chunk (B, H, A) in dataset units and the
        sampled future tokens (B, L, V, D) (None without future conditioning) out."""
        c = self.config
        b = context_tokens.shape[0]
        if isinstance(generator, int):
            generator = torch.Generator().manual_seed(generator)
        text = self.encode_text(instructions)
        future = None
        if self.uses_future:
            times = torch.tensor(c.context_times(), device=self.device).expand(b, -1)
            future_times = torch.tensor(c.future_times(c.future_steps), device=self.device).expand(b, -1)
            future = self.rollout(context_tokens, times, future_times, text, 1, generator)[:, 0]
        memory = self.memory(
            anchor_features,
            future,
            self.normalize_state(state),
            self.normalize_actions(history),
            text,
            history_mask=history_mask.to(self.device),
        )
        chunk = self.sample(self.precompute(memory), generator=generator)
        return self.unnormalize_actions(chunk), future

    def forward(
        self, batch: Mapping[str, Any], num_rollouts: int = 8, p_oracle: float = 0.5, reduction: str = "mean"
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """`loss`, as the forward pass (so that a DistributedDataParallel wrapper all-reduces its gradients)."""
        return self.loss(batch, num_rollouts, p_oracle, reduction)


__all__ = ["CONDITIONINGS", "DeltaWAM"]
