"""The DINO-to-RGB head: backbone features -> pixels, to look at feature maps and predicted futures as pictures.

features (B, D, h, w) -> undo the backbone's final LayerNorm affine -> embed -> [cls; patches] + fixed 2D sin-cos
-> ViT blocks -> norm -> one patch of pixels per token -> unpatchify -> ImageNet de-normalisation.
Parameter names are the official `RGBHead`'s (HF ViT layer names), so `Amazon-FAR/rgb-head-imagenet` loads by name.
"""

import math

import torch
import torch.nn.functional as F
from deltawam_common.hub import PretrainedMixin
from torch import nn

from deltatok.backbone import IMAGENET_MEAN, IMAGENET_STD, DinoBackbone
from deltatok.configuration_deltatok import RGBHeadConfig


def sincos_table(grid: int, dim: int) -> torch.Tensor:
    """(grid * grid, dim): token t = i * grid + j gets [sin(i w), cos(i w), sin(j w), cos(j w)]."""
    assert dim % 4 == 0, f"the sin-cos table needs a width divisible by 4, got {dim}"
    omega = 1.0 / 10000 ** (torch.arange(dim // 4, dtype=torch.float64) / (dim // 4))
    i, j = torch.meshgrid(
        torch.arange(grid, dtype=torch.float64), torch.arange(grid, dtype=torch.float64), indexing="ij"
    )
    i, j = i.reshape(-1, 1) * omega, j.reshape(-1, 1) * omega
    return torch.cat([i.sin(), i.cos(), j.sin(), j.cos()], dim=1).float()


class SelfAttention(nn.Module):
    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        assert dim % num_heads == 0, f"width {dim} is not divisible by {num_heads} heads"
        self.num_heads = num_heads
        self.query, self.key, self.value = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)

    def forward(self, x_bld: torch.Tensor) -> torch.Tensor:
        b, length, d = x_bld.shape

        def heads(proj: nn.Linear) -> torch.Tensor:
            return proj(x_bld).view(b, length, self.num_heads, d // self.num_heads).transpose(1, 2)

        out = F.scaled_dot_product_attention(heads(self.query), heads(self.key), heads(self.value))
        return out.transpose(1, 2).reshape(b, length, d)


class Dense(nn.Module):
    """One linear layer under the name `dense` (the HF ViT layout the released weights use)."""

    def __init__(self, dim_in: int, dim_out: int):
        super().__init__()
        self.dense = nn.Linear(dim_in, dim_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dense(x)


class Attention(nn.Module):
    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.attention = SelfAttention(dim, num_heads)
        self.output = Dense(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.output(self.attention(x))


class RGBHeadBlock(nn.Module):
    """Pre-norm ViT block: x + attn(LN(x)), then x + MLP(LN(x)) with an exact GELU."""

    def __init__(self, dim: int, num_heads: int, mlp_size: int, eps: float):
        super().__init__()
        self.layernorm_before = nn.LayerNorm(dim, eps=eps)
        self.attention = Attention(dim, num_heads)
        self.layernorm_after = nn.LayerNorm(dim, eps=eps)
        self.intermediate = Dense(dim, mlp_size)
        self.output = Dense(mlp_size, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attention(self.layernorm_before(x))
        return x + self.output(F.gelu(self.intermediate(self.layernorm_after(x))))


class RGBHead(nn.Module, PretrainedMixin):
    """`forward(features_bdhw)` is the official function: (B, D, h, w) -> float RGB (B, 3, h * p, w * p) in about
    [0, 1]. The backbone's final-LayerNorm weight and bias are buffers that are not saved (as in the official head):
    `reads_from(backbone)` sets them from the backbone the features come from (`use_backbone_norm` from tensors)."""

    config_class = RGBHeadConfig

    def __init__(self, config: RGBHeadConfig):
        super().__init__()
        self.config = c = config
        if c.image_size % c.patch_size:
            raise ValueError(f"image_size {c.image_size} is not a multiple of patch_size {c.patch_size}")
        self.grid = c.image_size // c.patch_size
        self.decoder_embed = nn.Linear(c.in_size, c.hidden_size)
        self.trainable_cls_token = nn.Parameter(torch.zeros(1, 1, c.hidden_size))
        table = torch.cat([torch.zeros(1, c.hidden_size), sincos_table(self.grid, c.hidden_size)])
        self.decoder_pos_embed = nn.Parameter(table[None], requires_grad=False)  # fixed, but saved
        self.decoder_layers = nn.ModuleList(
            RGBHeadBlock(c.hidden_size, c.num_heads, c.mlp_size, c.layer_norm_eps) for _ in range(c.depth)
        )
        self.decoder_norm = nn.LayerNorm(c.hidden_size, eps=c.layer_norm_eps)
        self.decoder_pred = nn.Linear(c.hidden_size, c.patch_size**2 * 3)
        self.register_buffer("norm_weight", torch.ones(c.in_size), persistent=False)
        self.register_buffer("norm_bias", torch.zeros(c.in_size), persistent=False)
        self.register_buffer("img_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("img_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.has_backbone_norm = False
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=self.config.initializer_range)
                nn.init.zeros_(m.bias)
        nn.init.trunc_normal_(self.trainable_cls_token, std=self.config.initializer_range)

    @torch.no_grad()
    def use_backbone_norm(self, weight: torch.Tensor, bias: torch.Tensor) -> "RGBHead":
        assert weight.shape == bias.shape == (self.config.in_size,), (
            f"the backbone's final norm is {tuple(weight.shape)} wide, the head reads {self.config.in_size}"
        )
        self.norm_weight.copy_(weight)
        self.norm_bias.copy_(bias)
        self.has_backbone_norm = True
        return self

    def reads_from(self, backbone: DinoBackbone) -> "RGBHead":
        """Ready to draw `backbone`'s features: its width checked, on its device, with its final norm."""
        if self.config.in_size != backbone.hidden_size:
            raise ValueError(f"the RGB head reads {self.config.in_size}-wide features; the backbone gives "
                             f"{backbone.hidden_size}")  # fmt: skip
        self.to(backbone.anchor.device)
        return self.use_backbone_norm(backbone.vit.norm.weight, backbone.vit.norm.bias)

    def pos_embed(self, h: int, w: int) -> torch.Tensor:
        """(1, 1 + h * w, hidden): the table, its patch part resized bicubically to grids other than the trained one."""
        if (h, w) == (self.grid, self.grid):
            return self.decoder_pos_embed
        cls, patches = self.decoder_pos_embed.split((1, self.grid**2), dim=1)
        patches = patches.reshape(1, self.grid, self.grid, -1).permute(0, 3, 1, 2)
        patches = F.interpolate(patches, size=(h, w), mode="bicubic", align_corners=False)
        return torch.cat([cls, patches.flatten(2).transpose(1, 2)], dim=1)

    def forward(self, features_bdhw: torch.Tensor) -> torch.Tensor:
        b, d, h, w = features_bdhw.shape
        assert d == self.config.in_size, f"features are {d} wide, the head reads {self.config.in_size}"
        if not self.has_backbone_norm:  # no file holds it, and without it the pictures are quietly wrong
            raise RuntimeError("call RGBHead.use_backbone_norm(weight, bias) with the backbone's final LayerNorm first")
        x = features_bdhw.flatten(2).transpose(1, 2)
        x = (x - self.norm_bias) / self.norm_weight
        x = torch.cat([self.trainable_cls_token.expand(b, -1, -1), self.decoder_embed(x)], dim=1)
        x = x + self.pos_embed(h, w)
        for layer in self.decoder_layers:
            x = layer(x)
        patches = self.decoder_pred(self.decoder_norm(x))[:, 1:]
        return unpatchify(patches, h, w, self.config.patch_size) * self.img_std + self.img_mean

    @torch.no_grad()
    def decode(self, features_bnd: torch.Tensor, grid_hw: tuple[int, int] | None = None) -> torch.Tensor:
        """Flattened feature maps (..., N, D), as `DinoBackbone` gives them -> uint8 RGB (..., 3, H, W)."""
        *lead, n, d = features_bnd.shape
        h, w = grid_hw or (math.isqrt(n), math.isqrt(n))
        assert h * w == n, f"grid {(h, w)} does not hold {n} patches: pass grid_hw"
        maps = features_bnd.reshape(-1, h, w, d).permute(0, 3, 1, 2)
        rgb = self(maps.to(self.decoder_embed.weight.dtype)).float()
        return (rgb.clamp(0, 1) * 255).round().to(torch.uint8).reshape(*lead, *rgb.shape[1:])


def unpatchify(patches_blk: torch.Tensor, h: int, w: int, p: int) -> torch.Tensor:
    """(B, h * w, p * p * 3), each token's pixels row-major with channels last -> (B, 3, h * p, w * p)."""
    b = patches_blk.shape[0]
    x = patches_blk.reshape(b, h, w, p, p, 3)
    return torch.einsum("bhwpqc->bchpwq", x).reshape(b, 3, h * p, w * p)
