"""LIBERO's config file: one per installation, so that a recreated or second environment never reads another's paths."""

import yaml
from deltawam_envs import libero_setup


def paths_of(root) -> dict:
    root = str(root)
    return {"benchmark_root": root, "bddl_files": f"{root}/bddl_files", "init_states": f"{root}/init_files",
            "datasets": f"{root}/datasets", "assets": f"{root}/assets"}  # fmt: skip


def test_each_installation_gets_its_own_config_and_a_stale_one_is_rewritten(tmp_path, monkeypatch):
    monkeypatch.setattr(libero_setup, "CONFIG_DIR", tmp_path / "cache")
    first = libero_setup.write_libero_config(paths_of(tmp_path / "venv-a"))
    second = libero_setup.write_libero_config(paths_of(tmp_path / "venv-b"))
    assert first != second
    assert yaml.safe_load((first / "config.yaml").read_text()) == paths_of(tmp_path / "venv-a")
    assert yaml.safe_load((second / "config.yaml").read_text()) == paths_of(tmp_path / "venv-b")
    # the same installation with another datasets path (LIBERO_DATASETS_PATH changed): ours, so brought up to date
    moved = {**paths_of(tmp_path / "venv-a"), "datasets": str(tmp_path / "elsewhere")}
    assert libero_setup.write_libero_config(moved) == first
    assert yaml.safe_load((first / "config.yaml").read_text()) == moved


def test_a_users_own_config_is_never_overwritten(tmp_path):
    own = tmp_path / "mine"
    own.mkdir()
    (own / "config.yaml").write_text(yaml.safe_dump({**paths_of(tmp_path / "x"), "datasets": "/data/libero"}))
    assert libero_setup.write_libero_config(paths_of(tmp_path / "venv"), own) == own
    assert yaml.safe_load((own / "config.yaml").read_text())["datasets"] == "/data/libero"
    empty = tmp_path / "empty"
    libero_setup.write_libero_config(paths_of(tmp_path / "venv"), empty)  # missing: written
    assert yaml.safe_load((empty / "config.yaml").read_text()) == paths_of(tmp_path / "venv")
