"""`deltawam demo`: the main job on the built-in task (record -> DeltaTok -> DeltaWorld -> policy -> closed loop ->
report), resumable stage by stage. `DemoConfig` and `demo` are what `deltawam demo` runs."""

from deltawam.demo.config import DemoConfig, demo_model
from deltawam.demo.run import demo

__all__ = ["DemoConfig", "demo", "demo_model"]
