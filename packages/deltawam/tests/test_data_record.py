"""`deltawam data record`: a LeRobot v3 dataset of the built-in expert, that survives being killed."""

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from deltawam.data.record import RecordConfig, record
from deltawam.data.writer import JOURNAL_DIR
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def killed_after(episodes: int, call: str) -> subprocess.CompletedProcess:
    """Run the Python statement `call` in a fresh process that SIGKILLs itself right after its `episodes`-th episode is
    saved (no cleanup of any kind runs: the state a crash or an OOM kill leaves)."""
    script = textwrap.dedent(f"""
        import os, signal
        from deltawam.data.writer import EpisodeWriter
        add = EpisodeWriter.add
        def add_then_die(self, *args, **kwargs):
            add(self, *args, **kwargs)
            if len(self.done) + len(self._pending) == {episodes}:
                os.kill(os.getpid(), signal.SIGKILL)
        EpisodeWriter.add = add_then_die
    """)
    return subprocess.run([sys.executable, "-c", script + call], capture_output=True, text=True, timeout=600)


def actions_of(ds: LeRobotDataset) -> list[np.ndarray]:
    frames = ds.hf_dataset.with_format("numpy")[:]
    ep, act = np.asarray(frames["episode_index"]), np.stack(frames["action"])
    return [act[ep == e] for e in range(ds.meta.total_episodes)]


def test_record_killed_mid_session_keeps_committed_episodes_and_resumes(tmp_path):
    out = tmp_path / "builtin"
    config = RecordConfig(episodes=4, resolution=32, out=str(out), commit_every=2, seed=3)
    # a run that is SIGKILLed after its third episode is saved (one commit of 2 done, the second session open)
    proc = killed_after(3, f"from deltawam.data.record import *; record({config!r})")
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    journal = json.loads((out / JOURNAL_DIR / "journal.json").read_text())
    assert journal["done"] == ["expert seed 3", "expert seed 4"]
    # the killed session left an unreadable data file and an info.json that counts 3 episodes
    assert json.loads((out / "meta" / "info.json").read_text())["total_episodes"] == 3

    summary = record(config)
    assert summary["episodes"] == 4 and summary["new"] == 2
    ds = LeRobotDataset("local/builtin", root=out)
    assert ds.meta.total_episodes == 4 and ds.fps == 20
    assert set(ds.meta.camera_keys) == {"observation.images.agentview", "observation.images.eye_in_hand"}
    item = ds[0]
    assert item["observation.images.agentview"].shape == (3, 32, 32)
    assert item["observation.state"].shape == (9,) and item["action"].shape == (7,)
    assert "block" in item["task"]
    # the expert episodes are exactly seeds 3..6 (re-recorded seed 5 is the same episode the killed run made)
    from deltawam_envs import expert_episodes

    expected = [ep.actions for ep in expert_episodes(4, resolution=32, seed=3)]
    for got, want in zip(actions_of(ds), expected, strict=True):
        np.testing.assert_allclose(got, want.astype(np.float32))
    assert ds.meta.stats["action"]["mean"].shape == (7,)

    # rerunning the finished command does nothing; asking for more extends; other settings are refused
    assert record(config)["new"] == 0
    with pytest.raises(ValueError, match="resolution"):
        record(RecordConfig(episodes=4, resolution=48, out=str(out)))


def test_record_refuses_foreign_folders_and_unknown_envs(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="another output folder"):
        record(RecordConfig(episodes=1, resolution=32, out=str(tmp_path / "x")))
    assert (tmp_path / "x" / "notes.txt").read_text() == "mine"
    with pytest.raises(ValueError, match="builtin"):
        record(RecordConfig(env="libero_spatial", out=str(tmp_path / "y")))
    assert not os.path.exists(tmp_path / "y")


def test_object_state_is_recorded_after_the_robot_state_and_fixes_the_folder(tmp_path):
    from deltawam_envs.pickplace import OBJECT_STATE

    out = tmp_path / "object"
    record(RecordConfig(episodes=1, resolution=32, out=str(out), object_state=True))
    ds = LeRobotDataset("local/object", root=out)
    assert ds.meta.features["observation.state"]["shape"] == (9 + len(OBJECT_STATE),)
    state = np.stack(ds.hf_dataset.with_format("numpy")[:]["observation.state"])
    assert np.ptp(state[:, 9:12], axis=0).max() > 0.05  # the block moves: picked up and carried to its pad
    target = 9 + OBJECT_STATE.index("target_x")
    assert np.ptp(state[:, target : target + 2], axis=0).max() == 0  # the target pad does not
    with pytest.raises(ValueError, match="object_state"):  # a vision-only rerun never extends this dataset
        record(RecordConfig(episodes=2, resolution=32, out=str(out)))


def test_record_explore_keeps_every_exploring_episode(tmp_path):
    out = tmp_path / "renders"
    summary = record(RecordConfig(episodes=2, resolution=32, out=str(out), explore=1.0, seed=7, commit_every=2))
    assert summary["episodes"] == 2 and summary["failed_seeds"] == []  # random motion fails, and is kept
    ds = LeRobotDataset("renders", root=out)
    assert ds.meta.total_episodes == 2 and ds.meta.total_frames == 2 * 150  # every step, to the time limit
    with pytest.raises(ValueError, match="object-state"):
        record(RecordConfig(episodes=1, resolution=32, out=str(tmp_path / "x"), explore=0.1, object_state=True))


# Two tiny episodes into a dataset of images (the commit is the same for videos), one commit per episode.
def tiny_episode(i: int) -> list:
    rng = np.random.default_rng(i)
    return [({"cam": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8), "state": rng.normal(size=3)},
             np.full(2, i + t / 10, np.float32), "task") for t in range(4)]  # fmt: skip


def write_two_episodes(root) -> None:
    from deltawam.data.writer import EpisodeWriter

    with EpisodeWriter(root, fps=10, settings={"kind": "test"}, commit_every=1, use_videos=False) as writer:
        for i in range(2):
            if f"ep{i}" not in writer.done:
                writer.add(f"ep{i}", tiny_episode(i), ["cam"])


def write_killed_at_step(root, step: int) -> None:
    """In a child process: SIGKILL at the `step`-th step of the writer's commits (the copies of the rewritten
    metadata, the journal, dropping the old copies), counted from the first commit."""
    import shutil
    import types

    import deltawam.data.writer as w

    count = [0]

    def before(f):
        def counted(*args, **kwargs):
            count[0] += 1
            if count[0] == step:
                os.kill(os.getpid(), signal.SIGKILL)
            return f(*args, **kwargs)

        return counted

    w.shutil = types.SimpleNamespace(copyfile=before(shutil.copyfile), copy2=shutil.copy2, rmtree=shutil.rmtree)
    w.atomic_write = before(w.atomic_write)
    w.EpisodeWriter._drop_copies_but = before(w.EpisodeWriter._drop_copies_but)
    write_two_episodes(root)


def test_a_kill_at_any_step_of_a_commit_leaves_a_readable_dataset_that_resumes(tmp_path):
    # commit 1 (episode 0) is steps 1-6 (4 copies, the journal, the drop); a kill before each step 7..12 of commit 2
    # leaves commit 1 or commit 2, whole.
    # The writers fork from one server that imported LeRobot once (20 s of imports each otherwise).
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["deltawam.data.writer", "lerobot.datasets.lerobot_dataset"])
    roots = {k: tmp_path / f"kill-{k}" for k in range(7, 13)}
    procs = {k: ctx.Process(target=write_killed_at_step, args=(root, k)) for k, root in roots.items()}
    for proc in procs.values():
        proc.start()
    for k, proc in procs.items():
        proc.join(300)
        assert proc.exitcode == -signal.SIGKILL, (k, proc.exitcode)
    for k, root in roots.items():
        done = json.loads((root / JOURNAL_DIR / "journal.json").read_text())["done"]
        assert done == (["ep0"] if k <= 11 else ["ep0", "ep1"]), (k, done)  # the journal is the switch
        write_two_episodes(root)  # reopen (rollback to the journal's commit) and finish
        ds = LeRobotDataset("local/x", root=root)
        assert ds.meta.total_episodes == 2, k
        np.testing.assert_allclose([a[:, 0] for a in actions_of(ds)], [[0, 0.1, 0.2, 0.3], [1, 1.1, 1.2, 1.3]],
                                   rtol=1e-6)  # fmt: skip
        assert [p.name for p in (root / JOURNAL_DIR).glob("committed*")] == ["committed-000002"], k


def test_a_failed_first_record_does_not_pin_the_folder_to_its_settings(tmp_path):
    out = tmp_path / "builtin"
    with pytest.raises(KeyError, match="front"):
        record(RecordConfig(episodes=1, resolution=32, out=str(out), cameras=("front",)))
    summary = record(RecordConfig(episodes=1, resolution=32, out=str(out)))  # the corrected command, same folder
    assert summary["episodes"] == 1
    assert LeRobotDataset("local/builtin", root=out).meta.total_episodes == 1


def test_a_dataset_names_its_values_and_pushes_its_provenance_not_its_journal(tmp_path, monkeypatch):
    """LeRobotDataset.push_to_hub, up to the upload call, with the ignore patterns huggingface_hub adds."""
    from deltawam.data.synthetic import write_synthetic_dataset
    from deltawam_envs.convention import ACTION_NAMES, STATE_NAMES
    from huggingface_hub.utils import filter_repo_objects
    from huggingface_hub.utils._paths import DEFAULT_IGNORE_PATTERNS
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = write_synthetic_dataset(tmp_path / "synthetic", episodes=2, length=10, resolution=32)
    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    assert features["observation.state"]["names"] == list(STATE_NAMES)
    assert features["action"]["names"] == list(ACTION_NAMES)
    provenance = json.loads((root / "meta" / "deltawam.json").read_text())
    assert provenance["episodes"] == 2 and provenance["settings"]["synthetic"] and provenance["fps"] == 20

    uploaded = []

    class Api:
        def create_repo(self, **kw):
            pass

        def upload_folder(self, folder_path, allow_patterns=None, ignore_patterns=None, **kw):
            files = [p.relative_to(folder_path).as_posix() for p in Path(folder_path).rglob("*") if p.is_file()]
            ignore = [*ignore_patterns, *DEFAULT_IGNORE_PATTERNS]
            uploaded.extend(filter_repo_objects(files, allow_patterns=allow_patterns, ignore_patterns=ignore))

    monkeypatch.setattr("lerobot.datasets.lerobot_dataset.HfApi", Api)
    monkeypatch.setattr("huggingface_hub.DatasetCard.push_to_hub", lambda *a, **kw: None)
    LeRobotDataset("user/synthetic", root=root).push_to_hub(tag_version=False)
    assert "meta/deltawam.json" in uploaded and "meta/info.json" in uploaded
    assert (root / JOURNAL_DIR / "journal.json").is_file()
    assert not [f for f in uploaded if "journal" in f or "committed" in f]
