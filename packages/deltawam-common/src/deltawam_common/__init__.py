"""What every DeltaWAM package shares and none owns (any package may depend on it; it depends on nothing)."""

__version__ = "0.1.0"
