"""`deltawam data bench`: throughput of the data paths on this machine (JSON to stdout).

Records `--episodes` built-in expert episodes (`data record`), writes them as a LIBERO-layout HDF5 and converts that
back (`data convert-libero`, replay + re-render + encode), builds the frozen-output cache of the recorded dataset for
the tiny WAMConfig (random weights; the paper's backbone costs far more per frame), then reads `--samples` training
samples without the cache, with it read per sample from its files, and with it held in memory (random order)."""

import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from deltawam.configs import DataBenchConfig


def bench(cfg: DataBenchConfig) -> dict:
    from deltawam_envs import expert_episodes, write_hdf5

    from deltawam.configuration_deltawam import WAMConfig
    from deltawam.data.cache import cache_for
    from deltawam.data.convert_libero import ConvertConfig, convert
    from deltawam.data.layout import SampleLayout
    from deltawam.data.record import RecordConfig, record
    from deltawam.data.samples import PolicySamples
    from deltawam.modeling_deltawam import DeltaWAM

    out: dict = {"episodes": cfg.episodes, "resolution": cfg.resolution, "torch_threads": torch.get_num_threads()}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tick = time.perf_counter()
        summary = record(RecordConfig(episodes=cfg.episodes, resolution=cfg.resolution, out=str(tmp / "rec")))
        out["record_s"] = time.perf_counter() - tick
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        frames = LeRobotDatasetMetadata("local/rec", root=tmp / "rec").total_frames
        out |= {"record_episodes_per_min": 60 * summary["episodes"] / out["record_s"], "frames": frames}
        write_hdf5(tmp / "demos.hdf5", expert_episodes(cfg.episodes, resolution=16))
        tick = time.perf_counter()
        convert(ConvertConfig(sources=[str(tmp / "demos.hdf5")], out=str(tmp / "conv"), resolution=cfg.resolution))
        out["convert_s"] = time.perf_counter() - tick
        out["convert_demos_per_min"] = 60 * cfg.episodes / out["convert_s"]

        config = WAMConfig.tiny()
        model = DeltaWAM(config)
        tick = time.perf_counter()
        cache = cache_for(model, tmp / "rec", tmp / "cache")
        out["cache_build_frames_per_s"] = frames / (time.perf_counter() - tick)
        layout = SampleLayout.of(config)
        order = np.random.default_rng(0).permutation(frames)[: cfg.samples]
        held = cache_for(model, tmp / "rec", tmp / "cache", memory_bytes=2**40)
        for name, samples in (("uncached", PolicySamples(tmp / "rec", layout, resolution=config.resolution)),
                              ("cached", PolicySamples(tmp / "rec", layout, cache=cache)),
                              ("cached_held", PolicySamples(tmp / "rec", layout, cache=held))):  # fmt: skip
            samples[int(order[0])]
            tick = time.perf_counter()
            for i in order:
                samples[int(i)]
            out[f"samples_per_s_{name}"] = len(order) / (time.perf_counter() - tick)
    print(json.dumps({k: round(v, 2) if isinstance(v, float) else v for k, v in out.items()}, indent=1))
    return out
