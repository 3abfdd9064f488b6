"""`deltaworld train pretrain | finetune`: Best-of-Many training of DeltaWorld on frozen delta tokens.

pretrain: folders of videos (Kinetics-style), 8-frame clips at random gaps, no language (reference doc §2.2-2.3).
finetune: LeRobot datasets, several views, the task string as instruction, suite-balanced, from official weights
(DeltaWAM §4.3). Both: bf16 autocast, JSONL metrics, atomic checkpoints with the whole training state, `--resume`.
"""

from pathlib import Path

import torch
import torch.distributed as dist
from deltawam_common.engine import TrainingRun, begin_run

from deltaworld.bom import bom_loss
from deltaworld.cache import CachedClipDataset, TokenCache, build_cache, fingerprint, named
from deltaworld.configs import TrainConfig
from deltaworld.data import ClipDataset, index_sources
from deltaworld.pipeline import (
    frozen_backbone,
    frozen_tokenizer,
    init_world,
    text_encoder,
    write_pipeline,
)


def make_dataset(config: TrainConfig, backbone, tokenizer, procs, length: int):
    """On-the-fly clips, or the same clips from the token cache (built by the main process on first use)."""
    if config.cache is None:
        return ClipDataset(config.data, length)
    if config.data.augment:
        raise ValueError("a token cache holds un-augmented clips: set --data.no-augment with --cache")
    folder = Path(config.cache)
    sources, _, _ = index_sources(config.data)
    tokenizer_name, backbone_name = named(config.tokenizer, tokenizer), named(config.backbone.model, backbone)
    expected = fingerprint(config.data, sources[0].views, tokenizer_name, backbone_name)
    if procs.is_main and not (folder / "index.json").is_file():
        build_cache(config.data, folder, backbone, tokenizer, tokenizer_name, backbone_name)
    if procs.world_size > 1:
        dist.barrier()
    cache = TokenCache(folder)
    cache.check(config.data, expected)
    return CachedClipDataset(config.data, cache, length)


def batch_tokens(batch: dict, backbone, tokenizer, device) -> torch.Tensor:
    """(B, T, V, D) delta tokens of a batch: read from the cache, or encoded from its frames (frozen, no grad)."""
    if "tokens" in batch:
        return batch["tokens"].to(device)
    frames = batch["frames"].to(device)  # (B, T, V, 3, R, R)
    with torch.no_grad():
        features = backbone(frames)
        return tokenizer.tokenize(features, backbone.black(*frames.shape[-2:]))


def train(config: TrainConfig) -> Path:
    """Returns the folder of the final model (save_pretrained layout + pipeline.json)."""
    procs = begin_run(config)
    tokenizer = frozen_tokenizer(config.tokenizer, procs.device)
    if tokenizer.config.hidden_size != config.model.token_dim:
        raise ValueError(
            f"tokenizer width {tokenizer.config.hidden_size} != --model.token-dim {config.model.token_dim}: "
            "make them equal"
        )
    backbone = frozen_backbone(config.backbone, procs.device)
    texts = text_encoder(config.text, procs.device)
    if texts is not None and texts.dim != config.model.text_dim:
        raise ValueError(f"text encoder width {texts.dim} != --model.text-dim {config.model.text_dim}: they must match")
    model = init_world(config.init, config.model).to(procs.device).train()
    run = TrainingRun(config, procs, model)
    data = make_dataset(config, backbone, tokenizer, procs, run.num_samples)

    for step, batch in run.steps(run.loader(data, drop_last=True)):
        tokens = batch_tokens(batch, backbone, tokenizer, procs.device)
        times = batch["times"].to(procs.device)
        text = None
        if texts is not None:
            text = tuple(x.to(procs.device) for x in texts(list(batch["instruction"])))
        # Query noise is a function of (seed, micro-batch, rank) alone: a resumed run draws exactly what it would have.
        noise_rng = torch.Generator(procs.device).manual_seed(hash((config.seed, run.micro, procs.rank)) % 2**62)
        with run.autocast:
            result = bom_loss(model, tokens, times, text, config.num_candidates, config.candidate_chunk,
                              config.loss_beta, net=run.net, generator=noise_rng)  # fmt: skip
        grad_norm = run.update(result.loss)

        done = step + 1
        if run.log_due(done):
            run.log(done, "clips", loss=result.loss.item(), mean_candidate_loss=result.scores_blk.mean().item(),
                    grad_norm=grad_norm.item(), distinct_winners=result.winners_bl.unique().numel(),
                    skipped=len(data.skipped))  # fmt: skip
        run.save_if_due(done, model.config.to_dict())

    final = run.out / "model"
    if procs.is_main:
        model.save_pretrained(final)
        write_pipeline(final, config.backbone, config.tokenizer, config.text, config.data.resolution)
    return final
