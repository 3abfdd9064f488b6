"""The two training stages: `deltawam train world` (stage 1, DeltaWorld fine-tuning through deltaworld's own
`train finetune`) and `deltawam train policy` (stage 2, the Action DiT with DeltaWorld frozen)."""
