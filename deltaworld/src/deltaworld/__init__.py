"""DeltaWorld: predicts the future of a video as one delta token per frame per camera."""

__version__ = "0.1.0"
