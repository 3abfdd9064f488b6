"""DeltaWorld: the predictor with multi-view camera embeddings and language modulation (DeltaWAM §4.1, §4.2).

Views: tokens (B, T, V, D) become one key sequence interleaved in time (t0v0, t0v1, t1v0, ...) with a learned camera
embedding added to each key and each query. The causal mask is on the frame index, so every view at step t sees all
views at steps < t. One Gaussian query noise is drawn per future step and shared by the views of that step.
Camera embeddings and the last language layer are zero-initialised: at init DeltaWorld is the official predictor.
"""

from pathlib import Path

import torch
from deltatok.official import read_official
from deltawam_common.hub import PretrainedMixin, check_state_dict
from torch import nn

from deltaworld.configuration_deltaworld import DeltaWorldConfig
from deltaworld.language import LanguageModulation
from deltaworld.predictor import History, Predictor

OFFICIAL_PREFIX = "predictor."


class DeltaWorld(nn.Module, PretrainedMixin):
    config_class = DeltaWorldConfig

    def __init__(self, config: DeltaWorldConfig):
        super().__init__()
        self.config = c = config
        self.predictor = Predictor(c)
        self.camera_keys = nn.Embedding(c.max_cameras, c.token_dim)
        self.camera_queries = nn.Embedding(c.max_cameras, c.hidden_size)
        self.language = (
            LanguageModulation(c.text_dim, c.hidden_size, c.num_layers, c.layer_norm_eps) if c.text_dim else None
        )
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.predictor.reset_parameters(self.config.initializer_range)
        nn.init.zeros_(self.camera_keys.weight)
        nn.init.zeros_(self.camera_queries.weight)
        if self.language is not None:
            self.language.reset_parameters(self.config.initializer_range)

    def check_views(self, num_views: int) -> None:
        if not 1 <= num_views <= self.config.max_cameras:
            raise ValueError(
                f"{num_views} views, but this DeltaWorld has camera embeddings for 1..{self.config.max_cameras}: "
                f"use fewer cameras or set max_cameras"
            )

    def modulation(self, text: tuple[torch.Tensor, torch.Tensor] | None) -> torch.Tensor | None:
        """Gated AdaLN parameters (B, layers, 6, hidden) from encoded text (tokens, mask); None = unconditioned."""
        if text is None:
            return None
        if self.language is None:
            raise ValueError("this DeltaWorld has no language conditioning (text_dim = 0): pass no instruction")
        return self.language(*text)

    def history(self, tokens_btvd: torch.Tensor, times_bt: torch.Tensor, first_frame: int = 0) -> History:
        """Keys/values of all views of T frames (frame indices first_frame .. first_frame + T - 1)."""
        b, t, v, d = tokens_btvd.shape
        assert times_bt.shape == (b, t), f"times {tuple(times_bt.shape)} do not match tokens {tuple(tokens_btvd.shape)}"
        self.check_views(v)
        keys = tokens_btvd + self.camera_keys.weight[:v].to(tokens_btvd.dtype)
        frames = torch.arange(first_frame, first_frame + t, device=tokens_btvd.device).repeat_interleave(v)
        return self.predictor.history(keys.reshape(b, t * v, d), times_bt.repeat_interleave(v, dim=1), frames)

    def predict(
        self,
        history: History,
        noise_bqh: torch.Tensor,
        times_bq: torch.Tensor,
        frames_q: torch.Tensor,
        num_views: int,
        modulation: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Tokens (B, Q, V, D) for Q queries (noise (B, Q, hidden), target times (B, Q), target frames (Q,)),
        each noise shared by the V views of its frame."""
        b, q, h = noise_bqh.shape
        self.check_views(num_views)
        queries = noise_bqh[:, :, None] + self.camera_queries.weight[:num_views].to(noise_bqh.dtype)
        out = self.predictor(
            queries.reshape(b, q * num_views, h),
            times_bq.repeat_interleave(num_views, dim=1),
            frames_q.repeat_interleave(num_views),
            history,
            modulation,
        )
        return out.view(b, q, num_views, -1)

    def sample_noise(self, *shape: int, device=None, generator: torch.Generator | None = None) -> torch.Tensor:
        """Gaussian queries N(0, initializer_range^2) of the predictor width."""
        noise = torch.randn(*shape, self.config.hidden_size, device=device, generator=generator)
        return noise * self.config.initializer_range

    def forward(
        self,
        tokens_btvd: torch.Tensor,
        times_bt: torch.Tensor,
        noise_blh: torch.Tensor,
        text: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Teacher-forced prediction of frames 1..T-1 from tokens of frames 0..T-2, in parallel: (B, T-1, V, D)."""
        return self.teacher_forced(tokens_btvd, times_bt, noise_blh, self.modulation(text))

    def teacher_forced(
        self, tokens_btvd: torch.Tensor, times_bt: torch.Tensor, noise_blh: torch.Tensor, modulation
    ) -> torch.Tensor:
        b, t, v, _ = tokens_btvd.shape
        assert noise_blh.shape[:2] == (b, t - 1), f"noise {tuple(noise_blh.shape)} for {t - 1} predicted frames"
        history = self.history(tokens_btvd[:, :-1], times_bt[:, :-1])
        frames = torch.arange(1, t, device=tokens_btvd.device)
        return self.predict(history, noise_blh, times_bt[:, 1:], frames, v, modulation)


def load_official(name_or_path: str | Path, config: DeltaWorldConfig | None = None) -> DeltaWorld:
    """A DeltaWorld whose predictor holds the official weights (`Amazon-FAR/deltaworld-kinetics`: a pytorch_model.bin,
    a folder holding one, or a hub id). Camera embeddings and language modulation keep their zero init. Fails naming
    every missing, unexpected or mis-shaped key."""
    config = config or DeltaWorldConfig.kinetics()
    state = read_official(name_or_path)
    foreign = sorted(k for k in state if not k.startswith(OFFICIAL_PREFIX))
    if foreign:
        raise ValueError(
            f"{name_or_path}: {len(foreign)} tensors outside '{OFFICIAL_PREFIX}' (e.g. {foreign[:4]}): this is not a "
            f"DeltaWorld predictor checkpoint (a DeltaTok one loads with deltatok.load_official)"
        )
    state = {k.removeprefix(OFFICIAL_PREFIX): v for k, v in state.items() if k.startswith(OFFICIAL_PREFIX)}
    model = DeltaWorld(config)
    check_state_dict(model.predictor, state, str(name_or_path))
    model.predictor.load_state_dict(state)
    return model.eval()
