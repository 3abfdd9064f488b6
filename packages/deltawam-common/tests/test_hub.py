"""PretrainedMixin: one save/load for every model of the house, on huggingface_hub's ModelHubMixin."""

import dataclasses
import json
import os
import stat
from pathlib import Path

import pytest
import torch
from deltawam_common.files import atomic_write, replaced_folder
from deltawam_common.hub import PretrainedMixin
from torch import nn


@dataclasses.dataclass
class InnerConfig:
    width: int = 4


@dataclasses.dataclass
class TinyConfig:
    inner: InnerConfig = dataclasses.field(default_factory=InnerConfig)
    depth: int = 2

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TinyConfig":
        unknown = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"TinyConfig: unknown fields {unknown}")
        return cls(**{**data, "inner": InnerConfig(**data["inner"])})


class Tiny(nn.Module, PretrainedMixin):
    config_class = TinyConfig

    def __init__(self, config: TinyConfig):
        super().__init__()
        self.config = config
        self.layers = nn.Sequential(*(nn.Linear(config.inner.width, config.inner.width) for _ in range(config.depth)))


def test_a_saved_model_loads_back_the_same_with_its_nested_config(tmp_path):
    model = Tiny(TinyConfig(InnerConfig(width=6), depth=3))
    folder = model.save_pretrained(tmp_path / "tiny")
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "model.safetensors"]
    loaded = Tiny.from_pretrained(folder)
    assert loaded.config == model.config and isinstance(loaded.config.inner, InnerConfig) and not loaded.training
    x = torch.randn(2, 6)
    assert torch.equal(loaded.layers(x), model.layers(x))


def test_files_follow_the_umask_and_a_stale_config_fails_loudly(tmp_path):
    previous = os.umask(0o022)
    try:
        folder = Tiny(TinyConfig()).save_pretrained(tmp_path / "tiny")
    finally:
        os.umask(previous)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o755
    assert {stat.S_IMODE(p.stat().st_mode) for p in folder.iterdir()} == {0o644}
    config = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**config, "heads": 2}))
    with pytest.raises(ValueError, match=r"unknown fields \['heads'\]"):
        Tiny.from_pretrained(folder)


def test_a_crash_while_saving_leaves_the_old_checkpoint_whole(tmp_path, monkeypatch):
    old = Tiny(TinyConfig())
    folder = old.save_pretrained(tmp_path / "tiny")

    def crash(self, save_directory: Path) -> None:
        (save_directory / "model.safetensors").write_bytes(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(Tiny, "_save_pretrained", crash)
    with pytest.raises(KeyboardInterrupt):
        Tiny(TinyConfig()).save_pretrained(folder)
    assert [p.name for p in tmp_path.iterdir()] == ["tiny"]  # no temporary folder left
    monkeypatch.undo()
    assert torch.equal(Tiny.from_pretrained(folder).layers[0].weight, old.layers[0].weight)


def test_replaced_folder_swaps_a_whole_folder_in(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "stale.txt").write_text("old")
    with replaced_folder(tmp_path / "out") as tmp:
        (tmp / "new.txt").write_text("new")
        assert (tmp_path / "out" / "stale.txt").is_file()  # untouched until the block ends
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["new.txt"]


def test_push_to_hub_uploads_the_saved_folder(tmp_path, monkeypatch):
    import huggingface_hub

    uploaded = {}

    def create_repo(self, repo_id, **kwargs):
        return huggingface_hub.RepoUrl(f"https://huggingface.co/{repo_id}")

    def upload_folder(self, *, repo_id, folder_path, **kwargs):
        uploaded.update(repo_id=repo_id, files=sorted(p.name for p in Path(folder_path).iterdir()))
        return "commit"

    monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", create_repo)
    monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", upload_folder)
    model = Tiny(TinyConfig())
    model.save_pretrained(tmp_path / "tiny", push_to_hub=True, repo_id="someone/tiny")
    assert uploaded["repo_id"] == "someone/tiny"
    assert {"config.json", "model.safetensors"} <= set(uploaded["files"])


def test_atomic_write_leaves_old_file_on_failure(tmp_path):
    target = tmp_path / "f.bin"
    atomic_write(target, lambda tmp: Path(tmp).write_bytes(b"old"))

    with pytest.raises(TypeError):
        atomic_write(target, lambda tmp: Path(tmp).write_bytes(object()))  # type: ignore[arg-type]
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]
