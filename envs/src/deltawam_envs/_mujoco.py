"""MuJoCo, imported after the headless OpenGL backend is chosen (MuJoCo reads MUJOCO_GL once, at import): every module
of the package that renders takes `mujoco` from here."""

from ._gl import default_gl_backend

default_gl_backend()

import mujoco  # noqa: E402

__all__ = ["mujoco"]
