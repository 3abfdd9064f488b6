"""`DeltaWAMPolicy`: DeltaWAM behind LeRobot's policy API (`lerobot-train --policy.type=deltawam`, `lerobot-eval`).

- `forward(batch)`: the LeRobot batch (frames at the layout's offsets, actions -K..H-1, `*_is_pad`, `task`) goes
  through `deltawam.data.from_lerobot`, the conversion the non-LeRobot training uses too, into `DeltaWAM.loss`
  (stage 2: DeltaWorld frozen, the oracle/random branch of `num_rollouts`, flow matching on the chunk).
- `select_action(batch)`: one frame per call, as `lerobot-eval` feeds it. Each environment of the batch has its own
  `deltawam.online.OnlinePolicy` (ring buffers of DINO maps and delta tokens, the executed-action history, a query
  every `n_action_steps`, ensembled chunks); `reset()` drops them all. All environments go through each model call
  together (`deltawam.online.select_actions`: one backbone pass per step, one DeltaWorld and one DiT pass per query
  step). The batch comes normalised by LeRobot's preprocessor and the actions go out normalised, for the
  postprocessor: the model's own normaliser stays the identity.
- `predict_action_chunk(batch)`: observes the batch's frame into the same buffers and returns the whole chunk.
- Saving keeps the trained parts (DeltaWorld, the DiT, the history gate), from the
  state dict LeRobot hands over where it gives one, with the resolved `WAMConfig` (`deltawam.json`) and a copy of a
  tokenizer without a hub id: a policy loaded from its folder needs no training folder. The frozen backbone and text
  encoder load from their sources.
"""

import copy
from pathlib import Path

import numpy as np
import torch
from deltawam_common.files import load_safetensors
from lerobot.policies.pretrained import PreTrainedPolicy
from safetensors.torch import save_file

from deltawam.checkpoint import LEROBOT_CONFIG, LEROBOT_PREFIX
from deltawam.data.layout import IMAGE_PREFIX, SampleLayout, from_lerobot, to_uint8
from deltawam.lerobot.configuration_deltawam import DeltaWAMConfig
from deltawam.modeling_deltawam import DeltaWAM
from deltawam.online import OnlinePolicy, observe_all, query_all, select_actions
from deltawam.processing import fit_resolution

WEIGHTS = "model.safetensors"


class DeltaWAMPolicy(PreTrainedPolicy):
    config_class = DeltaWAMConfig
    name = "deltawam"

    def __init__(self, config: DeltaWAMConfig, dataset_stats: dict | None = None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        config.cameras = config.feature_cameras()  # saved resolved: the view order is part of the trained policy
        if config.pretrained_path:  # a saved policy: what it is comes from its own folder, not the training folders
            path, revision = str(config.pretrained_path), config.pretrained_revision
            wam = DeltaWAM.saved_config(path, LEROBOT_CONFIG, revision=revision)
        else:
            if config.init_seed is None:  # as every LeRobot policy: fresh ones differ, lerobot-train's --seed fixes it
                config.init_seed = int(torch.randint(2**31 - 1, ()))
            wam = config.wam_config()
        if dataset_meta is not None and abs(float(dataset_meta.fps) - wam.fps) > 1e-6:
            raise ValueError(f"the dataset runs at {dataset_meta.fps:g} fps, the policy at {wam.fps:g}: set "
                             f"--policy.fps={dataset_meta.fps:g} (LeRobot turns the frame offsets into times before "
                             "it builds the policy, so the policy cannot follow the dataset by itself)")  # fmt: skip
        self.model = DeltaWAM(wam, load_world=not config.pretrained_path)
        self.model.set_stage("policy")
        if config.pretrained_path and (runtime := config.runtime_overrides()):
            self.model.configure(**runtime)
        self.layout = SampleLayout.of(self.model.config)
        self._online: list[OnlinePolicy] = []

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config: DeltaWAMConfig | None = None, **kwargs):
        """LeRobot's loading, with `config.pretrained_path` naming the checkpoint, which `__init__` reads (LeRobot's
        own commands set it; a direct call does not)."""
        hub = {k: kwargs[k] for k in ("force_download", "token", "cache_dir", "local_files_only", "revision")
               if k in kwargs}  # fmt: skip
        config = copy.copy(config) if config else DeltaWAMConfig.from_pretrained(pretrained_name_or_path, **hub)
        config.pretrained_path = config.pretrained_path or pretrained_name_or_path
        config.pretrained_revision = config.pretrained_revision or hub.get("revision")
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    # -- training ----------------------------------------------------------------------------------------------------
    def get_optim_params(self) -> list[torch.nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]  # the DiT and the history gate

    def policy_batch(self, batch: dict) -> dict:
        out = from_lerobot(batch, self.layout)
        out["frames_tv3hw"] = fit_resolution(out["frames_tv3hw"], self.model.config.resolution)
        return out

    def forward(self, batch: dict, reduction: str = "mean") -> tuple[torch.Tensor, dict]:
        if reduction not in ("mean", "none"):
            raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
        plan = self.policy_batch(batch)
        args = (self.config.num_rollouts, self.config.p_oracle)
        return self.model.loss(plan, *args, reduction=reduction)  # (), or (B,) per sample for "none"

    # -- acting ------------------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """A new episode: every environment's buffers, history and chunk queue are dropped."""
        self._online = []

    def observations(self, batch: dict) -> list[dict]:
        """One envs-convention observation per batch element from a LeRobot observation batch (one frame)."""
        c = self.model.config
        keys = [IMAGE_PREFIX + cam for cam in c.cameras]
        missing = [k for k in keys if k not in batch]
        if missing:
            raise KeyError(
                f"observation lacks {missing}; it has {sorted(batch)} (set --policy.cameras or --rename_map)"
            )
        images = {}
        for cam, key in zip(c.cameras, keys, strict=True):
            x = batch[key]
            if x.dim() == 5:  # (B, T, 3, R, R): the current frame is the last one given
                x = x[:, -1]
            images[cam] = to_uint8(x).permute(0, 2, 3, 1).cpu().numpy()
        state = batch["observation.state"]
        state = (state[:, -1] if state.dim() == 3 else state).float().cpu().numpy()
        b = state.shape[0]
        task = batch.get("task", [""] * b)
        task = [task] * b if isinstance(task, str) else list(task)
        return [{**{cam: np.ascontiguousarray(images[cam][i]) for cam in c.cameras}, "state": state[i],
                 "instruction": str(task[i])} for i in range(b)]  # fmt: skip

    def _policies(self, observations: list[dict]) -> list[OnlinePolicy]:
        if not self._online:
            c = self.config
            self._online = [OnlinePolicy(self.model, seed=i, precision=c.inference_precision, graph=c.inference_graph)
                            for i in range(len(observations))]  # fmt: skip
            for policy, obs in zip(self._online, observations, strict=True):
                policy.reset(obs["instruction"])
        elif len(self._online) != len(observations):
            raise ValueError(f"batch of {len(observations)} observations, the episode started with "
                             f"{len(self._online)}: call reset() between episodes")  # fmt: skip
        return self._online

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> torch.Tensor:
        """(B, A) normalised: observe this frame, query every `n_action_steps` steps, ensemble."""
        observations = self.observations(batch)
        actions = select_actions(self._policies(observations), observations)  # one batched pass per model call
        return torch.from_numpy(np.stack(actions)).to(batch["observation.state"].device)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        """(B, H, A) normalised, after observing this frame (one sampled future per query)."""
        observations = self.observations(batch)
        policies = self._policies(observations)
        observe_all(policies, observations)
        return torch.stack(query_all(policies)).to(batch["observation.state"].device)

    # -- persistence ---------------------------------------------------------------------------------------------
    def _save_pretrained(self, save_directory, state_dict=None) -> None:
        """LeRobot's config, the trained parts (from `state_dict` when one is given: LeRobot gathers it under FSDP),
        and what acting needs beyond them: the resolved `WAMConfig` (the world's architecture, the frozen parts'
        sources) and the companions `DeltaWAM` checkpoints keep (the tokenizer when it has no hub id)."""
        save_directory = Path(save_directory)
        self.config._save_pretrained(save_directory)
        trained = {LEROBOT_PREFIX + k: v for k, v in self.model.trained_state().items()}
        if state_dict is not None:
            if missing := [k for k in trained if k not in state_dict]:
                raise ValueError(f"the state dict to save lacks {len(missing)} trained tensors ({missing[:3]} ...)")
            trained = {k: state_dict[k] for k in trained}
        trained = {k: v.detach().contiguous().cpu() for k, v in trained.items()}
        save_file(trained, str(save_directory / WEIGHTS), metadata={"format": "pt"})
        self.model.config.save(save_directory / LEROBOT_CONFIG)
        self.model.save_companions(save_directory)

    @classmethod
    def _load_as_safetensor(cls, model: "DeltaWAMPolicy", model_file: str, map_location: str, strict: bool):
        state = load_safetensors(model_file)
        foreign = sorted(k for k in state if not k.startswith(LEROBOT_PREFIX))
        if foreign:
            raise ValueError(f"{model_file} is not a DeltaWAMPolicy checkpoint (keys {foreign[:4]} ...)")
        model.model.load_trained_state({k.removeprefix(LEROBOT_PREFIX): v for k, v in state.items()}, model_file)
        return model
