"""`deltawam data convert-libero`: LIBERO-layout HDF5 demos replayed into a LeRobot v3 dataset, failed replays left
out and counted, resumable after a kill. The HDF5 is written the envs tests' way (`write_hdf5` of expert episodes,
one of them broken), so no download is needed; LIBERO's own files go through the same replay iterator."""

import json
import signal
import warnings

import numpy as np
import pytest
from deltawam.data.convert_libero import ConvertConfig, convert
from deltawam.data.writer import JOURNAL_DIR
from deltawam_envs import expert_episodes, write_hdf5
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from test_data_record import killed_after


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    episodes = list(expert_episodes(4, resolution=32, seed=40))
    broken = episodes[1]
    broken.actions = broken.actions.copy()
    broken.actions[:, 6] = -1.0  # never closes the gripper: its replay cannot succeed
    folder = tmp_path_factory.mktemp("demos")
    write_hdf5(folder / "pick_place_demo.hdf5", episodes)
    return folder, episodes


def test_convert_leaves_out_failed_replays_and_resumes_after_a_kill(demos, tmp_path):
    folder, episodes = demos
    out = tmp_path / "libero"
    # killed (SIGKILL) right after its third converted episode is saved: the first commit (2 episodes) survives
    config = ConvertConfig(sources=[str(folder)], out=str(out), resolution=48, commit_every=2)
    proc = killed_after(3, f"from deltawam.data.convert_libero import *; convert({config!r})")
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    journal = json.loads((out / JOURNAL_DIR / "journal.json").read_text())
    assert journal["done"] == ["pick_place_demo.hdf5:demo_0", "pick_place_demo.hdf5:demo_2"]
    assert list(journal["notes"]["failed"]) == ["pick_place_demo.hdf5:demo_1"]

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = convert(ConvertConfig(sources=[str(folder)], out=str(out), resolution=48, commit_every=1))
    assert not [w for w in caught if "demo_1" in str(w.message)]  # known to fail: not replayed again
    assert summary["episodes"] == 3 and summary["new"] == 1 and summary["demos"] == 4
    assert summary["failed"] == ["pick_place_demo.hdf5:demo_1"]
    ds = LeRobotDataset("local/libero", root=out)
    assert ds.meta.total_episodes == 3 and ds.fps == 20
    assert ds[0]["observation.images.eye_in_hand"].shape == (3, 48, 48)  # re-rendered at the chosen resolution
    frames = ds.hf_dataset.with_format("numpy")[:]
    ep, act = np.asarray(frames["episode_index"]), np.stack(frames["action"])
    for e, original in enumerate(episodes[i] for i in (0, 2, 3)):  # the recorded actions, in order
        np.testing.assert_allclose(act[ep == e], original.actions.astype(np.float32))
    assert ds.meta.tasks.index.tolist()[0] == episodes[0].instruction

    again = convert(ConvertConfig(sources=[str(folder)], out=str(out), resolution=48, commit_every=1))
    assert again["new"] == 0 and again["episodes"] == 3


def test_convert_errors(tmp_path):
    with pytest.raises(ValueError, match="--sources"):
        convert(ConvertConfig(out=str(tmp_path / "a")))
    with pytest.raises(FileNotFoundError, match="no \\*.hdf5"):
        convert(ConvertConfig(sources=[str(tmp_path)], out=str(tmp_path / "b")))
    with pytest.raises(ValueError, match="multiple of 16"):
        convert(ConvertConfig(sources=[str(tmp_path)], out=str(tmp_path / "b"), resolution=50))
