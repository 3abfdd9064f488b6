"""LeRobot's async inference with DeltaWAM in: `deltawam serve` (`serve.py`), the gRPC server (`policy_server.py`) and
the step timeline between it and the policy (`timeline.py`). Kept out of `deltawam.lerobot`, every submodule of which
LeRobot imports under `--policy.discover_packages_path=deltawam.lerobot`: LeRobot's server module opens
./logs/policy_server_<time>.log as it is imported, and it needs the `deltawam[async]` extra (grpc)."""
