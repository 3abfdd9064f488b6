"""`deltawam demo`: the main job on the built-in task (record -> DeltaTok -> DeltaWorld -> policy -> closed loop ->
report), resumable stage by stage: `config.DemoConfig` (torch-free, for `--help`) is what `run.demo` runs."""
