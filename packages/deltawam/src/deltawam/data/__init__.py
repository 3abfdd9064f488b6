"""Data for DeltaWAM: LeRobot v3 datasets recorded from the built-in expert or converted from LIBERO demonstrations,
training samples at the model's strides, and the on-disk cache of frozen-model outputs."""
