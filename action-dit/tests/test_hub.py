import dataclasses
import json

import pytest
import torch
from action_dit import ActionDiT
from adit_helpers import make_memory
from deltawam_common import hub


def test_save_and_load_roundtrip(model, cfg, tmp_path):
    out = model.save_pretrained(tmp_path / "ckpt")
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "model.safetensors"]  # no temp files left
    saved = json.loads((out / "config.json").read_text())
    assert saved["format"] == "action-dit/1" and saved["width"] == cfg.width
    assert [p["name"] for p in saved["memory"]] == [p.name for p in cfg.memory]
    loaded = ActionDiT.from_pretrained(out)
    assert not loaded.training and loaded.config == cfg
    mem = make_memory(cfg)
    torch.testing.assert_close(loaded.sample(mem, generator=0), model.sample(mem, generator=0), rtol=0, atol=0)
    half = ActionDiT.from_pretrained(str(out), dtype=torch.bfloat16)
    assert half.dtype == torch.bfloat16 and half.rope_cos.dtype == torch.float32


def test_load_errors(model, cfg, tmp_path):
    with pytest.raises(FileNotFoundError, match="not a checkpoint folder"):
        ActionDiT.from_pretrained(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="not a checkpoint folder"):
        ActionDiT.from_pretrained("./relative/nowhere")
    out = model.save_pretrained(tmp_path / "a")
    (out / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="no model.safetensors"):
        ActionDiT.from_pretrained(out)
    # weights of another layout than the config says
    other = ActionDiT(dataclasses.replace(cfg, depth=3))
    out = other.save_pretrained(tmp_path / "b")
    (out / "config.json").write_text(cfg.to_json())
    with pytest.raises(ValueError, match=r"unexpected \(20\): blocks\.2\."):
        ActionDiT.from_pretrained(out)


def test_hub_ids_go_through_huggingface_hub(model, tmp_path, monkeypatch):
    folder = model.save_pretrained(tmp_path / "snapshot")
    seen = []

    def fake_hf_hub_download(repo_id, filename, revision=None, **hub):
        seen.append((repo_id, filename, revision))
        return str(folder / filename)

    import huggingface_hub

    monkeypatch.setattr(huggingface_hub, "hf_hub_download", fake_hf_hub_download)
    loaded = ActionDiT.from_pretrained("someone/action-dit-tiny", revision="v1")
    assert seen == [("someone/action-dit-tiny", name, "v1") for name in ("config.json", "model.safetensors")]
    assert loaded.config == model.config
    assert hub.resolve_file(folder, "config.json") == folder / "config.json"
