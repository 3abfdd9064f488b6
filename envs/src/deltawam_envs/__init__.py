"""DeltaWAM simulation: LIBERO suites and perturbations, a fast built-in pick-and-place task, resumable evaluation."""

from ._gl import default_gl_backend

default_gl_backend()  # before anything imports mujoco

__version__ = "0.1.0"
