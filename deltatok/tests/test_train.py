import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from deltatok.configs import EvalConfig, PairConfig, TrainConfig
from deltatok.data import VideoPairs, make_pairs, random_resized_crop
from deltatok.evaluate import evaluate
from deltatok.train import log_cosh, train
from deltawam_common.engine import Checkpointer, warmup_constant
from safetensors.torch import load_file
from torch import nn


def tiny_run(source, out, steps, **overrides) -> TrainConfig:
    config = TrainConfig.tiny()
    config.data.source, config.out, config.steps = str(source), str(out), steps
    config.log_every, config.batch_size = 5, 4
    for key, value in overrides.items():
        setattr(config, key, value)
    return config


def test_log_cosh_matches_definition():
    d = torch.tensor([-30.0, -1.0, 0.0, 0.5, 3.0])
    assert torch.allclose(log_cosh(d, torch.zeros(5)), torch.log(torch.cosh(d.double())).mean().float())


def test_schedule_warms_up_holds_then_cools_down_to_zero():
    def rates(**kwargs):
        opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
        sched = warmup_constant(opt, **kwargs)
        out = []
        for _ in range(10):
            out.append(sched.get_last_lr()[0])
            opt.step()
            sched.step()
        return out

    assert rates(warmup_steps=2) == [0.5] + [1.0] * 9  # the official recipe: constant after the warm-up
    cool = rates(warmup_steps=2, steps=10, cooldown_steps=4)
    assert cool[:6] == [0.5] + [1.0] * 5
    assert cool[6:] == pytest.approx([1.0, 0.75, 0.5, 0.25])  # the last step still learns; the rate after it is 0
    with pytest.raises(ValueError, match="cooldown_steps"):
        warmup_constant(torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0), 2, steps=5, cooldown_steps=6)


def test_pairs_share_one_crop_and_flip():
    frames = torch.arange(2 * 3 * 40 * 60, dtype=torch.int64).reshape(2, 3, 40, 60) % 256
    frames[1] = frames[0]
    import numpy as np

    out = random_resized_crop(frames.to(torch.uint8), 32, (0.3, 1.0), (0.75, 1.33), True, np.random.default_rng(3))
    assert out.shape == (2, 3, 32, 32) and out.dtype == torch.uint8
    assert torch.equal(out[0], out[1])


def test_gaps_are_drawn_in_seconds(video_folder):
    data = VideoPairs(PairConfig(source=str(video_folder), resolution=32), length=200)
    gaps = [data[i]["gap_s"] for i in range(40)]
    assert min(gaps) >= 1 / 25 - 1e-6 and max(gaps) <= 1 / 3 + 1 / 25
    assert len(set(gaps)) > 3
    assert torch.equal(data[7]["frames"], data[7]["frames"])  # sample i is a pure function of (seed, i)


def test_unreadable_and_truncated_videos_are_skipped_and_counted(video_folder, tmp_path):
    import shutil

    folder = tmp_path / "mixed"
    shutil.copytree(video_folder, folder)
    (folder / "class_0" / "broken.mp4").write_bytes(b"not a video at all")
    good = next(folder.rglob("clip_0.mp4")).read_bytes()
    (folder / "class_1" / "truncated.mp4").write_bytes(good[: len(good) // 3])
    data = VideoPairs(PairConfig(source=str(folder), resolution=32), length=10)
    assert len(data.skipped) == 2 and len(data.videos) == 2
    assert data[0]["frames"].shape == (2, 3, 32, 32)


def test_empty_or_missing_source_fails_naming_it(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="empty"):
        make_pairs(PairConfig(source=str(tmp_path / "empty")), 1)
    with pytest.raises(FileNotFoundError, match="nowhere"):
        make_pairs(PairConfig(source=str(tmp_path / "nowhere")), 1)


def test_training_beats_copy_previous(video_folder, tmp_path):
    eval_config = EvalConfig(num_pairs=32, batch_size=16, out=str(tmp_path / "eval"))
    eval_config.data.source, eval_config.data.resolution = str(video_folder), 64
    eval_config.backbone = TrainConfig.tiny().backbone
    from deltatok import DeltaTok, DeltaTokConfig

    before = evaluate(eval_config, tokenizer=DeltaTok(DeltaTokConfig.tiny()))
    model_dir = train(tiny_run(video_folder, tmp_path / "run", steps=150, batch_size=8))
    eval_config.tokenizer = str(model_dir)
    after = evaluate(eval_config)
    assert after["copy_previous"]["mse"] == pytest.approx(before["copy_previous"]["mse"])
    assert after["deltatok"]["mse"] < 0.9 * before["deltatok"]["mse"]
    assert after["deltatok"]["mse"] < 0.95 * after["copy_previous"]["mse"]
    assert after["other_pair_token"]["mse"] > after["deltatok"]["mse"]  # the token carries this pair's change
    assert (tmp_path / "eval" / "pairs.png").stat().st_size > 1000
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines][-1] == 150 and all(x["lr"] > 0 for x in lines)


def test_resume_continues_exactly(video_folder, tmp_path):
    straight = tmp_path / "straight"
    train(tiny_run(video_folder, straight, steps=6, save_every=3, log_every=1))
    split = tmp_path / "split"
    train(tiny_run(video_folder, split, steps=3, save_every=3, log_every=1))
    with (split / "metrics.jsonl").open("a") as f:  # what a run killed after logging step 4 leaves, and a torn line
        f.write(json.dumps({"step": 4, "loss": 1.0}) + "\n" + '{"step": 5, "lo')
    train(tiny_run(video_folder, split, steps=6, save_every=3, log_every=1, resume=True))
    logged = [json.loads(x)["step"] for x in (split / "metrics.jsonl").read_text().splitlines()]
    assert logged == [1, 2, 3, 4, 5, 6]  # every step once, the resumed run's own
    a = load_file(straight / "model" / "model.safetensors")
    b = load_file(split / "model" / "model.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)
    sa = torch.load(straight / "checkpoints" / "step-0000006" / "training_state.pt", weights_only=True)
    sb = torch.load(split / "checkpoints" / "step-0000006" / "training_state.pt", weights_only=True)
    assert sa["step"] == sb["step"] == 6
    assert sa["scheduler"] == sb["scheduler"]
    exp_a = sa["optimizer"]["state"][0]["exp_avg_sq"]
    assert torch.equal(exp_a, sb["optimizer"]["state"][0]["exp_avg_sq"])


def test_resume_without_checkpoint_says_so(video_folder, tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train(tiny_run(video_folder, tmp_path / "fresh", steps=2, resume=True))


def test_crash_while_saving_keeps_the_previous_latest(video_folder, tmp_path, monkeypatch):
    out = tmp_path / "crash"
    train(tiny_run(video_folder, out, steps=2, save_every=2))
    ckpt = Checkpointer(out)
    assert ckpt.latest().name == "step-0000002"

    def boom(*args, **kwargs):
        raise KeyboardInterrupt("killed mid-write")

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_run(video_folder, out, steps=4, save_every=2, resume=True))
    assert ckpt.latest().name == "step-0000002"
    assert (ckpt.latest() / "training_state.pt").is_file()


def cli_train(source, out, *flags: str) -> list[str]:
    """`deltatok train --preset tiny` as a module command line, for subprocesses."""
    return ["-m", "deltatok.cli", "train", "--preset", "tiny", "--data.source", str(source), "--out", str(out), *flags]


@pytest.mark.slow
def test_killed_process_resumes(video_folder, tmp_path):
    """A real SIGKILL in the middle of a run, then --resume from the command line."""
    out = tmp_path / "killed"
    run = [sys.executable, *cli_train(video_folder, out, "--save-every", "5", "--batch-size", "2")]
    proc = subprocess.Popen([*run, "--steps", "400"], stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    ckpt = Checkpointer(out)
    deadline = time.time() + 120
    while (ckpt.latest() is None or ckpt.latest().name < "step-0000010") and time.time() < deadline:
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = int(ckpt.latest().name.split("-")[1])
    assert 10 <= killed_at < 400
    resumed = subprocess.run([*run, "--steps", str(killed_at + 5), "--resume"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    steps = [json.loads(x)["step"] for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps[-1] == killed_at + 5
    assert not list((out / "checkpoints").glob(".*tmp"))


@pytest.mark.slow
def test_torchrun_two_processes(video_folder, tmp_path):
    """The same command, data-parallel under torchrun (gloo on CPU): each step sees both processes' pairs."""
    out = tmp_path / "ddp"
    # --standalone: a free port, so that runs beside other jobs (or this test twice) do not collide on 29500
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    flags = ("--steps", "4", "--save-every", "2", "--log-every", "2", "--batch-size", "2")
    result = subprocess.run(
        torchrun + cli_train(video_folder, out, *flags), capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-3000:]
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [2, 4]  # one writer, not one per process
    assert all(r["processes"] == 2 for r in records)
    assert Checkpointer(out).latest().name == "step-0000004"


def test_init_from_saved_or_official_weights(tmp_path):
    from deltatok.train import init_model

    from deltatok import DeltaTok, DeltaTokConfig

    source = DeltaTok(DeltaTokConfig.tiny())
    source.save_pretrained(tmp_path / "saved")
    torch.save({"state_dict": source.state_dict()}, tmp_path / "pytorch_model.bin")
    for init in (tmp_path / "saved", tmp_path / "pytorch_model.bin"):
        config = TrainConfig.tiny()
        config.init = str(init)
        model = init_model(config)
        assert all(
            torch.equal(a, b) for a, b in zip(model.state_dict().values(), source.state_dict().values(), strict=True)
        )


class Regression(torch.utils.data.Dataset):
    """Sample i: a fixed random input and its target; the same data whatever the batch layout."""

    def __init__(self, n: int):
        g = torch.Generator().manual_seed(0)
        self.x, self.y = torch.randn(n, 6, generator=g), torch.randn(n, 2, generator=g)

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict:
        return {"x": self.x[i], "y": self.y[i]}


def run_steps(tmp_path, name: str, batch_size: int, grad_accum: int) -> tuple[nn.Module, list[float]]:
    from deltawam_common.engine import TrainingRun, begin_run
    from deltawam_common.loop import LoopConfig

    config = LoopConfig(out=str(tmp_path / name), steps=3, batch_size=batch_size, grad_accum=grad_accum, lr=1e-2,
                        warmup_steps=1, grad_clip=1.0, bf16=False, num_workers=0, device="cpu")  # fmt: skip
    procs = begin_run(config)
    model = nn.Sequential(nn.Linear(6, 16), nn.Tanh(), nn.Linear(16, 2))
    run = TrainingRun(config, procs, model)
    norms = []
    for _, batch in run.steps(run.loader(Regression(run.num_samples))):
        loss = ((run.net(batch["x"]) - batch["y"]) ** 2).mean()
        grad_norm = run.update(loss)
        if grad_norm is not None:
            norms.append(grad_norm.item())
    return model, norms


def test_accumulating_k_micro_batches_is_one_batch_k_times_larger(tmp_path):
    whole, whole_norms = run_steps(tmp_path, "whole", batch_size=8, grad_accum=1)
    split, split_norms = run_steps(tmp_path, "split", batch_size=2, grad_accum=4)
    assert len(split_norms) == 3  # one optimiser step per 4 micro-batches
    assert split_norms == pytest.approx(whole_norms, rel=1e-5)  # the same gradients, clipped alike
    for a, b in zip(whole.parameters(), split.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    fresh, _ = run_steps(tmp_path, "other", batch_size=8, grad_accum=2)  # twice the data per step: another result
    assert not torch.allclose(fresh[0].weight, whole[0].weight)
