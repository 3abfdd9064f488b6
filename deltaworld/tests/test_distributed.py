"""`deltaworld train` data-parallel under torchrun (gloo on CPU): fine-tuning with instructions through the token
cache, two processes. Every rank must end with the same weights (DDP all-reduces the winners' gradients), only rank 0
writes metrics and checkpoints, and what it saved loads."""

import json
import subprocess
import sys
import textwrap

import pytest
import torch
from deltawam_common.engine import Checkpointer
from deltaworld.modeling_deltaworld import DeltaWorld
from safetensors.torch import load_file

# Runs `deltaworld train ...` (its command line, unchanged) in each process, then saves this rank's weights so that
# the test can compare the ranks; rank 1 saves nothing else.
RANK_SCRIPT = textwrap.dedent(
    """
    import os, sys
    from safetensors.torch import save_file
    import deltawam_common.engine as engine
    from deltaworld.cli import parse

    models = []
    distribute = engine.distribute
    engine.distribute = lambda model, procs, *args: (models.append(model), distribute(model, procs, *args))[1]
    config, run = parse(sys.argv[1:])
    run(config)
    rank = os.environ["RANK"]
    save_file({k: v.contiguous() for k, v in models[0].state_dict().items()}, f"{config.out}/rank-{rank}.safetensors")
    """
)


@pytest.mark.slow
def test_torchrun_two_processes_agree_and_the_checkpoint_loads(assets, tmp_path):
    out = tmp_path / "ddp"
    script = tmp_path / "rank.py"
    script.write_text(RANK_SCRIPT)
    bb = assets["backbone"]
    args = ["train", "finetune", "--preset", "tiny", "--data.sources", assets["lerobot"], "--data.num-frames", "4",
            "--data.resolution", "32", "--backbone.model", bb.model, "--backbone.no-random-init",
            "--tokenizer", assets["tokenizer"], "--text.model", assets["text"], "--cache", str(tmp_path / "cache"),
            "--out", str(out), "--steps", "4", "--batch-size", "2", "--num-candidates", "8", "--candidate-chunk", "4",
            "--save-every", "2", "--log-every", "2", "--lr", "1e-3"]  # fmt: skip
    # --standalone: a free port, so that runs beside other jobs (or this test twice) do not collide on 29500
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script)]
    result = subprocess.run(torchrun + args, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-4000:]

    ranks = [load_file(out / f"rank-{r}.safetensors") for r in (0, 1)]
    for key in ranks[0]:
        torch.testing.assert_close(ranks[0][key], ranks[1][key], atol=0, rtol=0, msg=f"ranks differ at {key}")
    final = DeltaWorld.from_pretrained(out / "model")
    for key, value in final.state_dict().items():
        torch.testing.assert_close(value, ranks[0][key], atol=0, rtol=0, msg=key)
    # Training did something: the zero-initialised language and camera layers moved on both ranks alike.
    assert final.language.fc2.weight.abs().max() > 0 and final.camera_keys.weight[:2].abs().max() > 0
    latest = Checkpointer(out).latest()
    assert latest.name == "step-0000004"
    saved = load_file(latest / "model.safetensors")
    assert all(torch.equal(saved[k], ranks[0][k]) for k in saved)
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [2, 4]  # one writer, not one per process
    assert all(r["processes"] == 2 for r in records)
