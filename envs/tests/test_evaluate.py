import json
import os
import signal
import subprocess
import sys
import time

import av
import numpy as np
import pytest
from deltawam_envs.episode import EpisodeSpec, reset_args
from deltawam_envs.evaluate import evaluate
from deltawam_envs.pickplace import PickPlaceEnv
from deltawam_envs.policies import PickPlaceExpert, RandomPolicy
from deltawam_envs.results import read_records

sys.path.insert(0, os.path.dirname(__file__))
from helpers import FaultyExpert  # noqa: E402


def _lines(path):
    return [json.loads(x) for x in path.read_text().splitlines()]


def test_parallel_evaluation_writes_records_summary_and_videos(tmp_path):
    summary = evaluate(
        PickPlaceExpert(), "builtin", trials=3, seeds=(0, 1), workers=2, resolution=64, out_dir=str(tmp_path)
    )
    records = _lines(tmp_path / "episodes.jsonl")
    assert len(records) == 6 and len({r["key"] for r in records}) == 6
    assert all(r["status"] == "ok" for r in records)
    row = summary["tasks"]["builtin:pick_place"]
    assert row["success_rate"] == pytest.approx(sum(r["success"] for r in records) / 6) and row["success_rate"] > 0.8
    assert set(row["per_seed"]) == {"0", "1"}
    assert all((r["outcome"] == "success") == r["success"] for r in records)  # every episode says how it ended
    assert sum(row["outcomes"].values()) == 6
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["suites"]["builtin"]["episodes"] == 6
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["versions"]["mujoco"] == "3.3.0" and config["config"]["trials"] == 3
    assert "| builtin:pick_place |" in (tmp_path / "summary.md").read_text()
    videos = [r for r in records if r["video_path"]]
    assert len(videos) == 1 and videos[0]["seed"] == 0 and videos[0]["trial"] == 0  # first k=1 per task
    with av.open(videos[0]["video_path"]) as c:
        frames = list(c.decode(video=0))
    assert len(frames) == videos[0]["steps"] + 1 and (frames[0].width, frames[0].height) == (128, 64)


def test_hung_and_crashed_episodes_are_errors_and_the_run_goes_on(tmp_path):
    env = PickPlaceEnv()
    env.reset(**reset_args(EpisodeSpec("builtin", "pick_place", 0, 1)))
    trigger = env.block_pos()[:2]
    env.close()
    for mode, message in (("hang", "timeout"), ("crash", "worker died (exit code 3)")):
        out = tmp_path / mode
        evaluate(
            FaultyExpert(trigger, mode), "builtin", trials=3, seeds=(0,), workers=1, resolution=32,
            timeout_s=8, videos_per_task=0, out_dir=str(out),
        )  # fmt: skip
        by_trial = {r["trial"]: r for r in _lines(out / "episodes.jsonl")}
        assert by_trial[1]["status"] == "error" and message in by_trial[1]["error"]
        assert by_trial[0]["status"] == by_trial[2]["status"] == "ok" and by_trial[2]["success"]


def test_resume_after_kill_skips_finished_episodes(tmp_path):
    code = (
        "from deltawam_envs.evaluate import evaluate; from deltawam_envs.policies import PickPlaceExpert; "
        f"evaluate(PickPlaceExpert(), 'builtin', trials=12, seeds=(0,), workers=1, resolution=32, "
        f"videos_per_task=0, out_dir={str(tmp_path)!r})"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    log = tmp_path / "episodes.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not log.is_file() or len(log.read_text().splitlines()) < 3):
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)  # the run and its worker, mid-episode
    proc.wait()
    before = read_records(log)
    assert 3 <= len(before) < 12
    evaluate(
        PickPlaceExpert(), "builtin", trials=12, seeds=(0,), workers=0, resolution=32, videos_per_task=0,
        out_dir=str(tmp_path),
    )  # fmt: skip
    after = read_records(log)
    assert after[: len(before)] == before
    assert len(after) == 12 and len({r["key"] for r in after}) == 12  # nothing redone, nothing missing
    with pytest.raises(ValueError, match="resolution: 32 -> 64"):  # resuming must not mix settings
        evaluate(PickPlaceExpert(), "builtin", trials=12, workers=0, resolution=64, out_dir=str(tmp_path))


def test_random_policy_and_chunks(tmp_path):
    class Chunked(PickPlaceExpert):  # the expert's action repeated as a 2-step chunk
        def act(self, observation):
            a = super().act(observation)
            return [a, a]

    s = evaluate(Chunked(), "builtin", trials=2, seeds=(3,), workers=0, resolution=32, out_dir=str(tmp_path / "c"))
    assert s["tasks"]["builtin:pick_place"]["episodes"] == 2
    s = evaluate(
        RandomPolicy(), "builtin", trials=2, seeds=(3,), workers=0, resolution=32, max_steps=30,
        out_dir=str(tmp_path / "r"),
    )  # fmt: skip
    assert s["tasks"]["builtin:pick_place"]["success_rate"] == 0.0
    assert all(r["steps"] == 30 for r in read_records(tmp_path / "r" / "episodes.jsonl"))
    assert s["tasks"]["builtin:pick_place"]["outcomes"] == {"never lifted": 2}  # the table says how they failed
    table = (tmp_path / "r" / "summary.md").read_text()
    assert "| task | never lifted |\n|---|---|\n| builtin:pick_place | 2 |" in table
    with pytest.raises(TypeError, match="unknown evaluation option 'trails'"):
        evaluate(RandomPolicy(), "builtin", trails=3)


def test_libero_plus_is_skipped_with_a_message_when_absent(tmp_path, capsys):
    s = evaluate(RandomPolicy(), ["libero_plus:camera"], trials=1, workers=0, out_dir=str(tmp_path))
    assert s["tasks"] == {} and "LIBERO-Plus is not installed" in capsys.readouterr().out


def test_cli_options_map_to_config_fields(tmp_path, capsys):
    from deltawam_envs.cli import main

    out = tmp_path / "cli"
    main(["eval", "--preset", "smoke", "--tasks", "builtin", "--trials", "2", "--seeds", "4", "5", "--workers", "0",
          "--resolution", "32", "--max-steps", "150", "--perturbation", "lighting", "--severity", "0.2",
          "--out-dir", str(out)])  # fmt: skip
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert cfg["trials"] == 2 and cfg["seeds"] == [4, 5] and cfg["max_steps"] == 150 and cfg["resolution"] == 32
    assert cfg["perturbation"] == "lighting" and cfg["severity"] == 0.2 and cfg["videos_per_task"] == 1  # preset
    assert len(read_records(out / "episodes.jsonl")) == 4
    assert main(["list", "libero_spatail"]) == 2  # a name that does not exist: bad usage
    assert "valid:" in capsys.readouterr().err


@pytest.mark.parametrize("option, value", [("--trials", "0"), ("--max-steps", "0"), ("--workers", "-1"),
                                           ("--resolution", "30"), ("--timeout-s", "0")])  # fmt: skip
def test_cli_refuses_counts_that_mean_nothing_in_one_line(tmp_path, capsys, option, value):
    from deltawam_envs.cli import main

    assert main(["eval", "--preset", "smoke", "--out-dir", str(tmp_path / "x"), option, value]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and option.lstrip("-").replace("-", "_") in err, err
    assert not (tmp_path / "x").exists()  # refused before anything was written


@pytest.mark.parametrize("argv, says", [(["demos", "--n", "0"], "--n must be >= 1"),
                                        (["list", "nosuch"], "unknown suite 'nosuch'")])  # fmt: skip
def test_other_commands_refuse_in_one_line(tmp_path, capsys, argv, says):
    from deltawam_envs.cli import main

    assert main([*argv, *(["--out", str(tmp_path / "d.hdf5")] if argv[0] == "demos" else [])]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("deltawam-envs: ") and says in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "d.hdf5").exists()


def test_two_shards_merge_into_the_unsharded_run(tmp_path, capsys):
    from deltawam_envs.cli import main

    common = ["eval", "--preset", "smoke", "--tasks", "builtin", "--trials", "3", "--seeds", "0", "1", "--workers", "0",
              "--resolution", "32", "--max-steps", "150"]  # fmt: skip
    assert main([*common, "--out-dir", str(tmp_path / "all")]) == 0
    for k in (1, 2):
        assert main([*common, "--shard", f"{k}/2", "--out-dir", str(tmp_path / f"s{k}")]) == 0
    sizes = [len(read_records(tmp_path / f"s{k}" / "episodes.jsonl")) for k in (1, 2)]
    assert sizes == [3, 3]  # every second episode each, none twice
    assert main(["merge", str(tmp_path / "merged"), str(tmp_path / "s2"), str(tmp_path / "s1")]) == 0

    def outcome(folder):
        return {r["key"]: (r["success"], r["steps"]) for r in read_records(tmp_path / folder / "episodes.jsonl")}

    assert outcome("merged") == outcome("all") and len(outcome("all")) == 6
    merged, single = (json.loads((tmp_path / f / "summary.json").read_text()) for f in ("merged", "all"))
    assert merged["tasks"] == single["tasks"]
    assert sorted(p.name for p in (tmp_path / "merged" / "videos").iterdir()) == sorted(
        p.name for p in (tmp_path / "all" / "videos").iterdir()
    )
    capsys.readouterr()
    assert main(["merge", str(tmp_path / "again"), str(tmp_path / "s1")]) == 1  # a shard is missing
    assert "every shard 1/N .. N/N" in capsys.readouterr().err
    assert main([*common, "--shard", "3/2", "--out-dir", str(tmp_path / "bad")]) == 2
    assert "1 <= K <= N" in capsys.readouterr().err and not (tmp_path / "bad").exists()


class SteeringLanes:
    """A `LanePolicy`: actions a fixed function of the state, and a log of every state each episode was asked about
    and of every batch size (the policy stays in this process, so the log is readable after the run)."""

    def __init__(self):
        self.lanes, self.episodes, self.batches = {}, [], []
        self.weights = np.random.default_rng(0).normal(size=(7, 9)) * 0.5

    def reset_lane(self, lane: int, instruction: str) -> None:
        self.lanes[lane] = []
        self.episodes.append(self.lanes[lane])

    def act_lanes(self, lanes, observations):
        self.batches.append(len(lanes))
        states = [np.asarray(o["state"], dtype=np.float64) for o in observations]
        for lane, state in zip(lanes, states, strict=True):
            self.lanes[lane].append(np.round(state, 5).tolist())
        return [np.tanh(self.weights @ s) for s in states]

    def reset(self, instruction: str) -> None:
        self.reset_lane(0, instruction)

    def act(self, observation):
        return self.act_lanes([0], [observation])[0]


def test_lanes_serve_every_worker_from_this_process_in_batches(tmp_path):
    """Two workers, one policy here: the episodes see the same observations as in one process, and the workers'
    observations are answered together."""
    common = dict(trials=2, seeds=(0,), resolution=32, max_steps=15, videos_per_task=0)
    alone, served = SteeringLanes(), SteeringLanes()
    evaluate(alone, "builtin", workers=0, out_dir=str(tmp_path / "alone"), **common)
    evaluate(served, "builtin", workers=2, out_dir=str(tmp_path / "served"), **common)
    assert len(served.episodes) == 2 and sorted(served.episodes) == sorted(alone.episodes)
    assert all(len(e) == 15 for e in served.episodes)  # one query per step, every step
    assert max(served.batches) == 2 and sum(served.batches) == 30  # both workers' observations in one call
    assert all(r["status"] == "ok" for r in _lines(tmp_path / "served" / "episodes.jsonl"))
