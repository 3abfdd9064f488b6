import sys
import types

import pytest
from deltawam_common.exports import lazy_exports


def _package(tmp_path, monkeypatch, name: str) -> types.ModuleType:
    folder = tmp_path / name
    folder.mkdir()
    (folder / "__init__.py").write_text("")
    (folder / "heavy.py").write_text("LOADED = True\n\ndef answer():\n    return 42\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    package = __import__(name)
    monkeypatch.setitem(sys.modules, name, package)
    return package


def test_a_name_is_imported_when_first_asked_for(tmp_path, monkeypatch):
    package = _package(tmp_path, monkeypatch, "lazy_pkg_a")
    names, getattr_ = lazy_exports("lazy_pkg_a", {"answer": "lazy_pkg_a.heavy"})
    assert names == ["answer"] and "lazy_pkg_a.heavy" not in sys.modules
    assert getattr_("answer")() == 42 and "lazy_pkg_a.heavy" in sys.modules
    with pytest.raises(AttributeError, match="has no attribute 'question'"):
        getattr_("question")
    assert package.__name__ == "lazy_pkg_a"


def test_a_name_that_is_also_a_submodule_is_refused(tmp_path, monkeypatch):
    _package(tmp_path, monkeypatch, "lazy_pkg_b")
    with pytest.raises(ImportError, match=r"\['heavy'\] are also submodules"):
        lazy_exports("lazy_pkg_b", {"heavy": "lazy_pkg_b.heavy"})
