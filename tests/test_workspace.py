"""The house itself: every package is registered, versioned, and depends on its siblings by version range."""

import importlib
import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
WORKSPACE = tomllib.loads((ROOT / "pyproject.toml").read_text())
MEMBERS = WORKSPACE["tool"]["uv"]["workspace"]["members"]


def project(member: str) -> dict:
    return tomllib.loads((ROOT / member / "pyproject.toml").read_text())["project"]


PROJECTS = {project(m)["name"]: (m, project(m)) for m in MEMBERS}


def test_run_tests_every_member_in_order():
    listed = re.search(r"^PACKAGES=\(([^)]*)\)", (ROOT / "run").read_text(), re.M).group(1).split()
    assert sorted(listed) == sorted(MEMBERS)
    for member, meta in PROJECTS.values():
        for dep in map(Requirement, meta.get("dependencies", [])):
            if dep.name in PROJECTS:  # a sibling is tested before its dependents
                assert listed.index(PROJECTS[dep.name][0]) < listed.index(member), f"{member} runs before {dep.name}"


def test_root_installs_every_member():
    assert {Requirement(d).name for d in WORKSPACE["project"]["dependencies"]} == set(PROJECTS)


@pytest.mark.parametrize("name", sorted(PROJECTS))
def test_package_shape_and_version(name):
    member, meta = PROJECTS[name]
    folder = ROOT / member
    assert (folder / "README.md").stat().st_size > 200, f"{member} needs a README that shows its use"
    assert list((folder / "tests").glob("test_*.py")), f"{member} has no tests"
    module = importlib.import_module(name.replace("-", "_"))
    assert module.__version__ == meta["version"], f"{name}: __version__ {module.__version__} != {meta['version']}"


@pytest.mark.parametrize("name", sorted(PROJECTS))
def test_siblings_are_declared_with_ranges_that_hold(name):
    _, meta = PROJECTS[name]
    for dep in map(Requirement, meta.get("dependencies", [])):
        if dep.name in PROJECTS:
            version = PROJECTS[dep.name][1]["version"]
            ops = {spec.operator for spec in dep.specifier}
            assert "<" in ops and (">=" in ops or ">" in ops), f"{name} -> {dep}: give a range (>=x,<y)"
            assert dep.specifier.contains(version), f"{name} -> {dep} excludes {dep.name} {version}"
