"""DeltaWAM: a World-Action Model whose unit of foresight is one delta token per camera per future step.

It composes the frozen DINOv3 backbone and DeltaTok tokenizer (`deltatok`), the DeltaWorld predictor (`deltaworld`) and
the flow-matching Action DiT (`action_dit`), and adds the two training stages on LeRobot datasets, evaluation
(`deltawam_envs`), deployment on the PiPER arm (`robot_piper`), benchmarks and the LeRobot policy plugin.
"""

__version__ = "0.1.0"
