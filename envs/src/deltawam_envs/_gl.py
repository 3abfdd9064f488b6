"""Pick a headless OpenGL backend before MuJoCo loads, and explain a missing one."""

import os

GL_BACKENDS = ("egl", "osmesa", "glfw")


def default_gl_backend() -> None:
    # MuJoCo reads MUJOCO_GL once, at import: without a display EGL is the only backend that works out of the box.
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
    if os.environ.get("MUJOCO_GL") in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


class GLBackendError(RuntimeError):
    pass


def gl_error(cause: BaseException) -> GLBackendError:
    current = os.environ.get("MUJOCO_GL", "<unset>")
    others = [b for b in GL_BACKENDS if b != current]
    return GLBackendError(
        f"cannot create an OpenGL context for rendering (MUJOCO_GL={current}): {cause!r}. "
        f"Try MUJOCO_GL={' or MUJOCO_GL='.join(others)}: egl needs libegl1 (headless), osmesa needs libosmesa6 "
        "(apt-get install libosmesa6), glfw needs a display. Set it before Python starts."
    )
