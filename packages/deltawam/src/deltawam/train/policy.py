"""`deltawam train policy`: stage 2, the Action DiT with DeltaWorld frozen (DESIGN.md section 2, paper recipe).

Per sample: the context tokens go through ONE batched DeltaWorld rollout of K = 8 branches; the oracle branch (least
MSE against the tokens of the true future) conditions the DiT with probability 0.5, a random branch otherwise; the loss
is action_dit's flow matching on the normalised chunk (`DeltaWAM.loss`). Data: one or more LeRobot datasets, drawn
source-first (suite-balanced) by a pure function of (seed, sample index), so that `--resume` sees the very batches the
uninterrupted run would have. The loop is deltawam_common.engine's TrainingRun, as for every trainer of the house: bf16
autocast, gradient accumulation, clipping, JSONL metrics, atomic checkpoints with the whole training state, torchrun /
accelerate data-parallel. The policy is written as a
save_pretrained folder under `<out>/model` at every checkpoint and at the end.
"""

import dataclasses
from pathlib import Path

import numpy as np
import torch
from deltawam_common.engine import TrainingRun, begin_run, write_config
from torch import nn
from torch.utils.data import Dataset

from deltawam.configs import PolicyStageConfig
from deltawam.configuration_deltawam import WAMConfig
from deltawam.data.cache import cache_for
from deltawam.data.layout import SampleLayout
from deltawam.data.samples import PolicySamples, match_dataset, open_metadata, policy_stats
from deltawam.modeling_deltawam import DeltaWAM
from deltawam.parts import config_from_world


class BalancedSamples(Dataset):
    """Item i of `length` is a pure function of (seed, i): a source (uniformly, when balanced; else by size), then a
    frame within it."""

    def __init__(self, datasets: list, length: int, seed: int, balanced: bool = True):
        self.datasets, self.length, self.seed, self.balanced = datasets, length, seed, balanced
        sizes = np.array([len(d) for d in datasets], dtype=np.float64)
        if (sizes == 0).any():
            raise ValueError(f"empty dataset(s) among the sources (frames per source: {sizes.astype(int).tolist()})")
        self.weights = np.full(len(datasets), 1 / len(datasets)) if balanced else sizes / sizes.sum()

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict:
        rng = np.random.default_rng([self.seed, index])
        source = int(rng.choice(len(self.datasets), p=self.weights))
        return self.datasets[source][int(rng.integers(len(self.datasets[source])))]


def check_dims(samples: list[PolicySamples], config: WAMConfig) -> None:
    for ds in samples:
        for key, dim in (("observation.state", config.state_dim), ("action", config.action_dim)):
            shape = tuple(ds.meta.features[key]["shape"])
            if shape != (dim,):
                raise ValueError(f"{ds.root}: {key} has shape {shape}, the policy expects ({dim},): set --model.*-dim")


def dataset_stats(sources: list[str]) -> dict:
    """The normalisation statistics of all sources together (LeRobot's aggregation of each `meta.stats`)."""
    stats = [policy_stats(s) for s in sources]
    if len(stats) == 1:
        return stats[0]
    from lerobot.datasets.compute_stats import aggregate_stats

    merged = aggregate_stats([open_metadata(s).stats for s in sources])
    return {k: merged[k] for k in ("observation.state", "action")}


def open_samples(config: "PolicyStageConfig", model: DeltaWAM, layout: SampleLayout) -> list[PolicySamples]:
    """One `PolicySamples` per source: frames decoded per sample, or (with --cache) the frozen outputs read from a
    frame cache per source, built on first use (episodes sharded over the processes) and refused if stale."""
    out = []
    for i, source in enumerate(config.sources):
        cache = None
        if config.cache:
            folder = Path(config.cache) / f"{i:02d}-{Path(source).name or 'source'}"
            cache = cache_for(model, source, folder, config.cache_dtype, round(config.cache_memory_gb * 2**30))
        out.append(PolicySamples(source, layout, resolution=model.config.resolution, cache=cache))
    check_dims(out, model.config)
    return out


class TrainedParts(nn.Module):
    """A view of the parts a checkpoint holds (shared with the model, not copies): what `Checkpointer` saves."""

    def __init__(self, model: DeltaWAM):
        super().__init__()
        self.world, self.dit, self.normalizer = model.world, model.dit, model.normalizer
        self.history_gate = model.history_gate


def build_model(config: PolicyStageConfig) -> DeltaWAM:
    wam = config_from_world(config.model, config.world) if config.world else config.model
    if config.init:
        model = DeltaWAM.from_pretrained(config.init)
        if model.config.dit_config() != wam.dit_config():
            raise ValueError(f"--init {config.init} has another DiT layout than --model: make them the same")
        return model
    return DeltaWAM(wam)


def train(config: PolicyStageConfig) -> Path:
    """Returns the folder of the trained policy (`<out>/model`)."""
    if not config.sources:
        raise ValueError("no data: set --sources to one or more LeRobot datasets")
    config = dataclasses.replace(config, model=match_dataset(config.model, open_metadata(config.sources[0])))
    procs = begin_run(config)
    model = build_model(config).to(procs.device)
    model.set_stage("policy")
    wam = model.config
    write_config(dataclasses.replace(config, model=wam), procs)  # the model as the world folder and --init made it
    datasets = open_samples(config, model, SampleLayout.of(wam))
    if not config.init:
        model.set_stats(dataset_stats(config.sources))

    # a conditioning mode without the predicted tokens leaves the `summary` memory part without a gradient
    unused = wam.conditioning != "delta_tokens" or wam.future_steps == 0
    run = TrainingRun(config, procs, model, checkpointed=TrainedParts(model), find_unused_parameters=unused)
    data = BalancedSamples(datasets, run.num_samples, config.seed, config.balance_sources)

    model.train()
    for step, batch in run.steps(run.loader(data, drop_last=True)):
        with run.autocast:
            loss, parts = run.net(batch, config.num_rollouts, config.p_oracle)
        grad_norm = run.update(loss)

        done = step + 1
        if run.log_due(done):
            run.log(done, "samples", grad_norm=grad_norm.item(), history_gate=model.history_gate.item(),
                    **{("loss" if k == "flow_loss" else k): v for k, v in parts.items()})  # fmt: skip
        if run.save_if_due(done, wam.to_dict()) is not None:
            model.save_pretrained(run.out / "model")

    if procs.world_size > 1:
        torch.distributed.barrier()
    return run.out / "model"
