"""A package's public names imported on first use (PEP 562), so that `import package` and the command line built on
`deltawam_common.commands` start without torch, MuJoCo or LIBERO.

    __all__, __getattr__ = lazy_exports(__name__, {"DeltaTok": "deltatok.modeling_deltatok", ...})
"""

import importlib
import pkgutil
import sys
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(package: str, exports: Mapping[str, str]) -> tuple[list[str], Callable[[str], Any]]:
    """`__all__` and the module `__getattr__` of `package`, which imports `exports[name]` (a module) when `name` is
    first asked for. A name may not be one of the package's submodules: the import system binds a submodule on its
    package once anything imports it, and the name would silently turn into that module."""
    submodules = {m.name for m in pkgutil.iter_modules(sys.modules[package].__path__)}
    if clashes := sorted(set(exports) & submodules):
        raise ImportError(f"{package}: exported names {clashes} are also submodules; export them under other names")

    def __getattr__(name: str) -> Any:
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return sorted(exports), __getattr__
