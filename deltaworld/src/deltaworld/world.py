"""A ready-to-run world model: frozen backbone + tokenizer (+ text encoder) around a DeltaWorld, resolved from a
trained folder's pipeline.json or from the official releases; frames in, sampled futures out."""

from dataclasses import dataclass
from pathlib import Path

import torch
from deltatok.modeling_deltatok import DeltaTok

from deltatok import BackboneConfig, DinoBackbone
from deltaworld.configuration_deltaworld import DELTATOK_KINETICS, TextEncoderConfig
from deltaworld.language import TextEncoder
from deltaworld.modeling_deltaworld import DeltaWorld, load_official
from deltaworld.pipeline import frozen_backbone, frozen_tokenizer, read_pipeline, text_encoder
from deltaworld.rollout import decode_rollout, rollout


@dataclass
class WorldModel:
    world: DeltaWorld
    tokenizer: DeltaTok
    backbone: DinoBackbone
    text: TextEncoder | None
    resolution: int

    @classmethod
    def load(cls, world: str, tokenizer: str = "", backbone: str = "", text: str = "", resolution: int = 0,
             device: str | torch.device = "cpu") -> "WorldModel":  # fmt: skip
        """Empty arguments come from `world`'s pipeline.json, else the official releases (DINOv3 ViT-B/16 at 512,
        deltatok-kinetics, no language)."""
        if not world:
            raise ValueError("no world model: set --world to a DeltaWorld folder or official weights (.bin or hub id)")
        device = torch.device(device)
        saved = read_pipeline(world)
        path = Path(world)
        model = DeltaWorld.from_pretrained(path) if (path / "model.safetensors").is_file() else load_official(world)
        bb = BackboneConfig(**saved["backbone"]) if "backbone" in saved else BackboneConfig()
        if backbone:
            bb = BackboneConfig(model=backbone)
        text_config = TextEncoderConfig(**saved["text"]) if saved.get("text") else TextEncoderConfig(model="")
        if text:
            text_config = TextEncoderConfig(model=text)
        out = cls(
            model.to(device).eval(),
            frozen_tokenizer(tokenizer or saved.get("tokenizer") or DELTATOK_KINETICS, device),
            frozen_backbone(bb, device),
            text_encoder(text_config, device),
            resolution or saved.get("resolution", 512),
        )
        if out.tokenizer.config.hidden_size != model.config.token_dim:
            raise ValueError(
                f"tokenizer width {out.tokenizer.config.hidden_size} does not match the world model's token width "
                f"{model.config.token_dim}: pass the tokenizer it was trained with (--tokenizer)"
            )
        return out

    @property
    def device(self) -> torch.device:
        return next(self.world.parameters()).device

    def encode_text(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor] | None:
        if self.text is None or self.world.language is None:
            return None
        return tuple(x.to(self.device) for x in self.text(instructions))

    @torch.no_grad()
    def features(self, frames_btv3hw: torch.Tensor) -> torch.Tensor:
        return self.backbone(frames_btv3hw.to(self.device))

    @torch.no_grad()
    def tokenize(self, features_btvnd: torch.Tensor) -> torch.Tensor:
        """(B, T, V, D): token t = g(map t-1, map t), token 0 = g(black, map 0) (DeltaWorld's clip convention)."""
        return self.tokenizer.tokenize(features_btvnd, self.backbone.black(self.resolution, self.resolution))

    @torch.no_grad()
    def forecast(
        self,
        features_btvnd: torch.Tensor,
        times_bt: torch.Tensor,
        future_times_bl: torch.Tensor,
        num_samples: int,
        instructions: list[str] | None = None,
        noise_blkh: torch.Tensor | None = None,
        tokens_btvd: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sampled future tokens (B, K, L, V, D) and their decoded DINO maps (B, K, L, V, N, D) after context maps
        (B, T, V, N, D) at times (B, T) in seconds; the queries `noise_blkh`, or drawn here; the context's tokens
        `tokens_btvd` (`tokenize`) where the caller has them."""
        tokens = self.tokenize(features_btvnd) if tokens_btvd is None else tokens_btvd
        text = self.encode_text(instructions) if instructions is not None else None
        times, future_times = times_bt.to(self.device), future_times_bl.to(self.device)
        future = rollout(self.world, tokens, times, future_times, num_samples, text, noise_blkh)
        return future, decode_rollout(self.tokenizer, future, features_btvnd[:, -1])

    @torch.no_grad()
    def decode_truth(self, features_btvnd: torch.Tensor, context: int, shift: int = 0,
                     tokens_btvd: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
        """The true future tokens decoded recurrently from the last context map, (B, L, V, N, D): what a perfect
        token-space predictor would give through this tokenizer. `shift` > 0 decodes clip (b + shift) mod B's tokens
        from clip b's map instead: what the decoder gives without knowing this clip's future. `tokens_btvd`: the
        whole clip's tokens (`tokenize`) where the caller has them."""
        tokens = (self.tokenize(features_btvnd) if tokens_btvd is None else tokens_btvd)[:, context:]
        return self.tokenizer.detokenize(tokens.roll(-shift, dims=0), features_btvnd[:, context - 1])
