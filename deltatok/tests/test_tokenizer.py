import dataclasses
from pathlib import Path

import pytest
import torch
from deltatok.modeling_deltatok import grid_of

from deltatok import DeltaTok, DeltaTokConfig


@pytest.fixture(scope="module")
def tokenizer():
    torch.manual_seed(0)
    model = DeltaTok(DeltaTokConfig.tiny()).eval()
    with torch.no_grad():  # move off the near-identity init so that every path matters
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model


def test_paper_size_parameters():
    model = DeltaTok(DeltaTokConfig.paper())
    assert sum(p.numel() for p in model.parameters()) == 170_380_320  # the released checkpoint's count


def test_tokenize_is_pairwise_encode(tokenizer):
    features, black = torch.randn(2, 4, 3, 16, 64), torch.randn(16, 64)  # (B, T, V, N, D)
    with torch.no_grad():
        tokens = tokenizer.tokenize(features, black)
        assert tokens.shape == (2, 4, 3, 64)
        assert torch.allclose(tokens[:, 0], tokenizer.encode(black.expand(2, 3, 16, 64), features[:, 0]), atol=1e-5)
        assert torch.allclose(tokens[:, 2], tokenizer.encode(features[:, 1], features[:, 2]), atol=1e-5)


def test_token_depends_on_both_frames_and_order(tokenizer):
    a, b = torch.randn(2, 16, 64).unbind(0)
    with torch.no_grad():
        ab, ba, aa = tokenizer.encode(a, b), tokenizer.encode(b, a), tokenizer.encode(a, a)
    assert not torch.allclose(ab, ba, atol=1e-3) and not torch.allclose(ab, aa, atol=1e-3)
    assert torch.allclose(ab.norm(), torch.tensor(64**0.5), rtol=0.5)  # LayerNorm'd token


def test_frame_embeddings_mark_previous_then_current(tokenizer):
    # xy_embed[0] is added to every patch of the previous map, xy_embed[1] to the current's (the official order):
    # moving embedding 0 by delta must be the same as moving the previous map by delta, and not the current map.
    prev, cur, delta = *torch.randn(2, 16, 64).unbind(0), torch.randn(64)
    moved = DeltaTok(tokenizer.config).eval()
    moved.load_state_dict(tokenizer.state_dict())
    with torch.no_grad():
        moved.xy_embed.weight[0] += delta
        token = moved.encode(prev, cur)
        assert torch.allclose(token, tokenizer.encode(prev + delta, cur), atol=1e-5)
        assert not torch.allclose(token, tokenizer.encode(prev, cur + delta), atol=1e-3)


def test_decoder_starts_as_copy_previous():
    config = dataclasses.replace(DeltaTokConfig.tiny(), layer_scale_init=1e-5)  # the paper's init
    model = DeltaTok(config).eval()  # every block starts near the identity
    prev, cur = torch.randn(2, 16, 64), torch.randn(2, 16, 64)
    with torch.no_grad():
        assert (model(prev, cur) - prev).abs().max() < 1e-2


def test_detokenize_chains_decodes(tokenizer):
    tokens, start = torch.randn(2, 3, 64), torch.randn(2, 16, 64)
    with torch.no_grad():
        maps = tokenizer.detokenize(tokens, start)
        step2 = tokenizer.decode(tokens[:, 1], tokenizer.decode(tokens[:, 0], start))
    assert maps.shape == (2, 3, 16, 64)
    assert torch.allclose(maps[:, 1], step2, atol=1e-5)


def test_rope_uses_the_grid(tokenizer):
    prev, cur = torch.randn(1, 8, 64), torch.randn(1, 8, 64)
    with pytest.raises(ValueError, match="not a square grid"):
        tokenizer.encode(prev, cur)
    with torch.no_grad():
        assert not torch.allclose(tokenizer.encode(prev, cur, (2, 4)), tokenizer.encode(prev, cur, (4, 2)), atol=1e-4)
    assert grid_of(16, None) == (4, 4)


def test_rope_augmentation_only_in_training(tokenizer):
    prev, cur = torch.randn(1, 16, 64), torch.randn(1, 16, 64)
    with torch.no_grad():
        assert torch.equal(tokenizer.encode(prev, cur), tokenizer.encode(prev, cur))
        tokenizer.train()
        try:
            assert not torch.allclose(tokenizer.encode(prev, cur), tokenizer.encode(prev, cur))
        finally:
            tokenizer.eval()


def test_from_pretrained_rejects_another_size(tokenizer, tmp_path):
    tokenizer.save_pretrained(tmp_path / "tiny")
    config = (tmp_path / "tiny" / "config.json").read_text().replace('"mlp_hidden": 128', '"mlp_hidden": 96')
    (tmp_path / "tiny" / "config.json").write_text(config)
    with pytest.raises(ValueError, match=r"mlp\.up_proj\.weight"):
        DeltaTok.from_pretrained(tmp_path / "tiny")


def test_from_pretrained_rejects_unknown_config_fields(tokenizer, tmp_path):
    tokenizer.save_pretrained(tmp_path / "tiny")
    path = tmp_path / "tiny" / "config.json"
    path.write_text(path.read_text().replace("{", '{"use_delta": false,', 1))
    with pytest.raises(ValueError, match="unknown fields"):
        DeltaTok.from_pretrained(tmp_path / "tiny")


def test_saved_files_follow_the_umask(tokenizer, tmp_path):
    import os

    from deltawam_common.files import atomic_write

    old = os.umask(0o027)
    try:
        tokenizer.save_pretrained(tmp_path / "tok")
        atomic_write(tmp_path / "note.txt", lambda p: Path(p).write_text("x"))
    finally:
        os.umask(old)
    files = [*(tmp_path / "tok").iterdir(), tmp_path / "note.txt"]
    assert {p.name: p.stat().st_mode & 0o777 for p in files} == {p.name: 0o640 for p in files}  # not mkstemp's 0600
