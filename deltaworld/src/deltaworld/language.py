"""Language conditioning (DeltaWAM §4.1): a frozen T5 encoder, a trainable projection with mask-mean pooling, and the
generator of the gated AdaLN modulation of every predictor block, zero-initialised so that conditioning starts as a
no-op."""

import hashlib
import inspect
from pathlib import Path

import torch
from torch import nn

from deltaworld.configuration_deltaworld import TextEncoderConfig
from deltaworld.predictor import NUM_MODULATIONS


class TextEncoder(nn.Module):
    """Frozen T5 encoder (transformers' public classes; a hub id or a local folder). `forward(instructions)` returns
    tokens (B, S, text_dim) and mask (B, S). Each distinct instruction is encoded once and cached on the CPU."""

    def __init__(self, config: TextEncoderConfig):
        super().__init__()
        self.config = config
        from transformers import AutoTokenizer, T5EncoderModel  # here: seconds of import, only where T5 is used

        self.tokenizer = AutoTokenizer.from_pretrained(config.model)
        self.encoder = T5EncoderModel.from_pretrained(config.model).eval().requires_grad_(False)
        self.dim = int(self.encoder.config.d_model)
        self._cache: dict[str, torch.Tensor] = {}

    def train(self, mode: bool = True) -> "TextEncoder":
        return super().train(False)  # frozen: no dropout, ever

    @torch.no_grad()
    def encode_one(self, instruction: str) -> torch.Tensor:
        """(S_i, text_dim) float32 for one instruction, S_i <= max_length (padding excluded)."""
        if instruction not in self._cache:
            device = next(self.encoder.parameters()).device
            ids = self.tokenizer(
                instruction, truncation=True, max_length=self.config.max_length, return_tensors="pt"
            ).input_ids.to(device)
            if ids.shape[1] == 0:  # "" (lerobot-eval's task for envs without one): T5's own encoding of it, </s>
                end = next(t for t in (self.tokenizer.eos_token_id, self.tokenizer.pad_token_id, 0) if t is not None)
                ids = torch.tensor([[end]], device=device)
            self._cache[instruction] = self.encoder(input_ids=ids).last_hidden_state[0].float().cpu()
        return self._cache[instruction]

    def forward(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        encoded = [self.encode_one(s) for s in instructions]
        length = max(e.shape[0] for e in encoded)
        tokens = torch.zeros(len(encoded), length, self.dim)
        mask = torch.zeros(len(encoded), length, dtype=torch.bool)
        for i, e in enumerate(encoded):
            tokens[i, : e.shape[0]], mask[i, : e.shape[0]] = e, True
        return tokens, mask


class LanguageModulation(nn.Module):
    """text tokens (B, S, text_dim) + mask -> Linear -> mask-mean pool -> LN -> Linear -> SiLU -> Linear (zero init)
    -> modulation (B, layers, 6, hidden): (scale, shift, gate) of the attention and of the MLP branch per block."""

    def __init__(self, text_dim: int, hidden: int, num_layers: int, eps: float = 1e-5):
        super().__init__()
        self.num_layers, self.hidden = num_layers, hidden
        self.text_proj = nn.Linear(text_dim, hidden)
        self.norm = nn.LayerNorm(hidden, eps=eps)
        self.fc1 = nn.Linear(hidden, hidden)
        self.fc2 = nn.Linear(hidden, num_layers * NUM_MODULATIONS * hidden)

    def reset_parameters(self, std: float) -> None:
        for m in (self.text_proj, self.fc1):
            nn.init.trunc_normal_(m.weight, std=std)
            nn.init.zeros_(m.bias)
        nn.init.zeros_(self.fc2.weight)  # the conditioned predictor starts as the unconditioned one
        nn.init.zeros_(self.fc2.bias)

    def forward(self, tokens_bsd: torch.Tensor, mask_bs: torch.Tensor) -> torch.Tensor:
        assert tokens_bsd.shape[:2] == mask_bs.shape, f"tokens {tuple(tokens_bsd.shape)} vs mask {tuple(mask_bs.shape)}"
        w = mask_bs.to(tokens_bsd.dtype).unsqueeze(-1)
        pooled = (self.text_proj(tokens_bsd) * w).sum(1) / w.sum(1).clamp_min(1.0)
        out = self.fc2(nn.functional.silu(self.fc1(self.norm(pooled))))
        return out.view(-1, self.num_layers, NUM_MODULATIONS, self.hidden)


# The tiny tokenizer's words, each one token as a real T5's common words are; the last sentence holds the built-in
# task's (`deltawam_envs.pickplace`): with its colours split into letters, the demo's policy without a forecast put
# the block on a wrong pad in 8-9 of 50 episodes at its weak training seed, with them one token in none of 150.
TINY_CORPUS = (
    "pick up the red block and put it in the basket. open the top drawer of the cabinet. push the plate to the "
    "front of the stove. put the bowl on the plate. turn on the stove. close the microwave. the shapes move left, "
    "right, up and down. a person walks a dog in the park. put both the soup and the sauce in the basket. "
    "place the yellow block on the green square. put it on the blue pad. the red target."
)


def build_tiny_text_encoder(folder: str | Path, d_model: int = 32, seed: int = 0) -> Path:
    """A random 1-layer T5 encoder and a BPE tokenizer trained here on a few sentences, every word of them merged
    into one token: a folder that `TextEncoder` loads like a real one, with no download (for tests and offline
    demos)."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    folder = Path(folder)
    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=True)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=1000, special_tokens=["<pad>", "</s>", "<unk>"], initial_alphabet=pre_tokenizers.ByteLevel.alphabet()
    )
    tok.train_from_iterator([TINY_CORPUS], trainer)
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", eos_token="</s>", unk_token="<unk>")
    fast.save_pretrained(folder)
    torch.manual_seed(seed)
    from transformers import T5Config, T5EncoderModel

    config = T5Config(
        vocab_size=len(fast), d_model=d_model, d_kv=16, d_ff=64, num_layers=1, num_heads=2, pad_token_id=0,
        eos_token_id=1, decoder_start_token_id=0,
    )  # fmt: skip
    T5EncoderModel(config).save_pretrained(folder)
    return folder


def tiny_text_encoder_digest() -> str:
    """8 hex digits of what `build_tiny_text_encoder` builds (its code and corpus): a cached build is current while
    they are unchanged."""
    return hashlib.sha256((inspect.getsource(build_tiny_text_encoder) + TINY_CORPUS).encode()).hexdigest()[:8]
