"""DeltaTok: one continuous token for the change between two frames' DINO feature maps.

encoder g:  [z_embed; prev + xy_embed[0]; cur + xy_embed[1]]  ->  LN(first token)          = delta token (D,)
decoder h:  [token; prev]                                       ->  last N tokens           = reconstructed cur (N, D)
Both maps of a pair share one 2D patch RoPE; the leading token is never rotated.
"""

import math

import torch
from deltawam_common.hub import PretrainedMixin
from torch import nn

from deltatok.configuration_deltatok import DeltaTokConfig
from deltatok.layers import PatchRope2D, TokenizerBlock


def grid_of(num_patches: int, grid_hw: tuple[int, int] | None) -> tuple[int, int]:
    """The patch grid of a flattened map; square unless given."""
    if grid_hw is not None:
        assert grid_hw[0] * grid_hw[1] == num_patches, f"grid {grid_hw} does not hold {num_patches} patches"
        return grid_hw
    side = math.isqrt(num_patches)
    if side * side != num_patches:
        raise ValueError(f"{num_patches} patches is not a square grid: pass grid_hw=(h, w)")
    return side, side


class DeltaTok(nn.Module, PretrainedMixin):
    config_class = DeltaTokConfig

    def __init__(self, config: DeltaTokConfig):
        super().__init__()
        self.config = c = config
        self.z_embed = nn.Embedding(1, c.hidden_size)
        self.xy_embed = nn.Embedding(2, c.hidden_size)  # 0 = previous frame, 1 = current frame
        self.rope = PatchRope2D(c.hidden_size // c.num_heads, c.rope_theta, c.rope_shift, c.rope_jitter, c.rope_rescale)

        def block() -> TokenizerBlock:
            return TokenizerBlock(c.hidden_size, c.num_heads, c.mlp_hidden, c.layer_scale_init, c.layer_norm_eps)

        self.encoder_blocks = nn.ModuleList(block() for _ in range(c.num_encoder_layers))
        self.decoder_blocks = nn.ModuleList(block() for _ in range(c.num_decoder_layers))
        self.norm = nn.LayerNorm(c.hidden_size, eps=c.layer_norm_eps)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        std = self.config.initializer_range
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=std)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        nn.init.trunc_normal_(self.z_embed.weight, std=std)
        nn.init.trunc_normal_(self.xy_embed.weight, std=std)

    def encode(
        self, prev_bnd: torch.Tensor, cur_bnd: torch.Tensor, grid_hw: tuple[int, int] | None = None
    ) -> torch.Tensor:
        """g(prev, cur): DINO maps (..., N, D) of two frames -> delta tokens (..., D)."""
        assert prev_bnd.shape == cur_bnd.shape, f"prev {tuple(prev_bnd.shape)} vs cur {tuple(cur_bnd.shape)}"
        *lead, n, d = prev_bnd.shape
        prev, cur = prev_bnd.reshape(-1, n, d), cur_bnd.reshape(-1, n, d)
        cos, sin = self.rope(grid_of(n, grid_hw))
        rope = (cos.repeat(2, 1), sin.repeat(2, 1))  # both maps share positions
        z = self.z_embed.weight.expand(prev.shape[0], 1, d)
        x = torch.cat([z, prev + self.xy_embed.weight[0], cur + self.xy_embed.weight[1]], dim=1)
        for blk in self.encoder_blocks:
            x = blk(x, rope)
        return self.norm(x[:, 0]).reshape(*lead, d)

    def decode(
        self, token_bd: torch.Tensor, prev_bnd: torch.Tensor, grid_hw: tuple[int, int] | None = None
    ) -> torch.Tensor:
        """h(token, prev): a token (..., D) applied to the previous map (..., N, D) -> the current map (..., N, D)."""
        *lead, n, d = prev_bnd.shape
        assert tuple(token_bd.shape) == (*lead, d), f"token {tuple(token_bd.shape)} does not match map {(*lead, n, d)}"
        rope = self.rope(grid_of(n, grid_hw))
        x = torch.cat([token_bd.reshape(-1, 1, d), prev_bnd.reshape(-1, n, d)], dim=1)
        for blk in self.decoder_blocks:
            x = blk(x, rope)
        return x[:, 1:].reshape(*lead, n, d)

    def forward(
        self, prev_bnd: torch.Tensor, cur_bnd: torch.Tensor, grid_hw: tuple[int, int] | None = None
    ) -> torch.Tensor:
        """Reconstruct `cur` through the one-token bottleneck: h(g(prev, cur), prev)."""
        return self.decode(self.encode(prev_bnd, cur_bnd, grid_hw), prev_bnd, grid_hw)

    def tokenize(
        self, features_btnd: torch.Tensor, black_nd: torch.Tensor, grid_hw: tuple[int, int] | None = None
    ) -> torch.Tensor:
        """Tokens of a whole clip in parallel: (B, T, [V,] N, D) -> (B, T, [V,] D).

        Token 0 encodes black -> frame 0 (the whole first frame), token t encodes frame t-1 -> t. `black_nd` is the map
        of an all-black image, broadcastable to one frame's map (N, D), (B, N, D) or (B, V, N, D)."""
        first = features_btnd[:, :1]
        black = black_nd.to(first.dtype)
        if black.dim() == features_btnd.dim() - 1:  # batched reference: insert the time axis
            black = black.unsqueeze(1)
        prev = torch.cat([black.expand_as(first), features_btnd[:, :-1]], dim=1)
        return self.encode(prev, features_btnd, grid_hw)

    def detokenize(
        self, tokens_btd: torch.Tensor, start_nd: torch.Tensor, grid_hw: tuple[int, int] | None = None
    ) -> torch.Tensor:
        """Recurrent decoding: apply tokens (B, T, [V,] D) one after another from the map `start` (B, [V,] N, D),
        each step decoding against the previous reconstruction. Returns the T reconstructed maps (B, T, [V,] N, D)."""
        maps, x = [], start_nd
        for t in range(tokens_btd.shape[1]):
            x = self.decode(tokens_btd[:, t], x, grid_hw)
            maps.append(x)
        return torch.stack(maps, dim=1)
