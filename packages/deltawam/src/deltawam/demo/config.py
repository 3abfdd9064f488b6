"""`DemoConfig`: what `deltawam demo` records, trains and evaluates, with the default (`paper`, the one the README's
first command runs) and `tiny` (the end-to-end test) presets."""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

from deltawam_envs.perturb import FAMILIES
from deltawam_envs.pickplace import PickPlaceEnv
from deltaworld.configuration_deltaworld import DeltaWorldConfig, TextEncoderConfig

from deltatok import BackboneConfig, DeltaTokConfig, RGBHeadConfig
from deltawam.configs import BackboneStageConfig, ProbeConfig
from deltawam.configuration_deltawam import TINY_TEXT, WAMConfig

# The built-in task's pretrained backbone (`deltawam pretrain-backbone`; PROVENANCE.md beside it says how it was made).
SHIPPED_BACKBONE = Path(__file__).parent / "assets" / "backbone"
# DemoConfig's counts that must be at least 1 (rgb_head_steps may be 0: no head)
COUNTS = ("episodes", "heldout_episodes", "prediction_clips", "tokenizer_steps", "tokenizer_batch",
          "tokenizer_eval_pairs", "world_steps", "world_batch", "world_candidates", "rgb_head_batch",
          "rgb_head_eval_frames", "policy_steps", "policy_cycles", "policy_batch", "policy_rollouts", "trials", "seeds",
          "robustness_trials")  # fmt: skip


def shipped_backbone() -> BackboneConfig:
    return BackboneConfig.of_folder(SHIPPED_BACKBONE)


def demo_model(resolution: int = 96, backbone: BackboneConfig | None = None) -> WAMConfig:
    """The demo's policy: the built-in task's pretrained DINOv3-architecture ViT (4 blocks, width 64; shipped, loaded
    as the released weights are), the tiny DeltaTok (trained by the demo), a tiny DeltaWorld (trained from scratch)
    and a small Action DiT, both views at `resolution` px. The text encoder is the tiny random T5, whose vocabulary
    holds the built-in task's words: an instruction is 8-12 tokens, the target colour one of them, near the end, so a
    shorter limit would cut off the one word that says where the block goes. No executed-action history:
    with it, behaviour cloning from 100 demonstrations copies the last actions instead of reading the scene (measured on
    this task with the true object state as the DiT's memory: 8/20 successes with the history, 14/20 without, after
    2000 steps). A query every 4 steps, not 8: the grasp needs the closer loop (15/30 successes at 8, 20/30 at 4, on
    held-out layouts with the same checkpoint). Each query's chunk alone, not ensembled with the older ones: those were
    predicted before the gripper reached the block or the pad, and averaged in they delay the close and the release
    (the vision-only DeltaWAM on 20 held-out layouts: 5/20 successes ensembled, 9/20 not; 2026-12-17). Eight sampled
    futures per query, the chunk their mean: DeltaWorld's uncertainty averaged over rather than one sample trusted
    (run v4's checkpoints, 100 held-out episodes, seeds 7 and 8: 67 successes with one future, 72 with 4, 74 with 8);
    the policy without a future averages eight of the DiT's chunks too, so that the ablation differs only in what
    conditions the DiT."""
    return WAMConfig(
        backbone=backbone or shipped_backbone(),
        tokenizer="",  # the demo sets its trained tokenizer here
        tokenizer_config=DeltaTokConfig.tiny(),
        world="",
        world_config=DeltaWorldConfig.tiny(),
        text=TextEncoderConfig(model=TINY_TEXT, max_length=16),
        resolution=resolution,
        history=0,
        execute=4,
        futures=8,
        ensemble=False,
        dit_width=128,
        dit_depth=3,
        dit_heads=4,
    )


def demo_rgb_head(model: WAMConfig) -> RGBHeadConfig:
    """A small DINO-to-RGB head for the demo's backbone, on its square grid (4 blocks of width 128)."""
    b = model.backbone
    return RGBHeadConfig(in_size=b.hidden_size, hidden_size=128, depth=4, num_heads=4, mlp_size=512,
                         patch_size=b.patch_size, image_size=model.resolution)  # fmt: skip


@dataclass
class DemoConfig:
    """`deltawam demo`: expert demonstrations -> DeltaTok -> DeltaWorld -> policy -> closed-loop evaluation -> report.
    Every stage writes its own folder under `out` and is skipped on a rerun once finished (resumable)."""

    out: str = "runs/demo"
    """every stage's folder goes under here; the report is <out>/report/index.md"""
    model: WAMConfig = field(default_factory=demo_model)
    episodes: int = 400
    """successful expert episodes to train on (seeds 0, 1, ...), recorded by `deltawam data record`; a vision-only
    policy needs the layouts: with 100 the DiT copies the training trajectories instead of finding the block (0/20
    successes, the gripper 10 cm from the block at best), with 400 it reaches it (5/20 after 8000 steps)"""
    noise: float = 0.3
    """DART noise on the expert's executed arm actions while recording (`deltawam data record --noise`); the held-out
    episodes are recorded without it"""
    turn: bool = False
    """the expert turns the gripper to the block's yaw (`deltawam data record --turn`)"""
    heldout_episodes: int = 40
    """expert episodes for the prediction metrics, seeds from `heldout_seed` on"""
    prediction_clips: int = 256
    """held-out clips DeltaWorld forecasts are scored on (`deltaworld eval`); its flags need the paired difference
    beyond two standard errors at every horizon, which 32 clips of 10 episodes could not show for a 19% margin"""
    heldout_seed: int = 100_000
    object_state: bool = False
    """an ablation: the policy's state also holds the true object state (block pose and target pad, `deltawam_envs`'
    OBJECT_STATE) besides its images; by default the policies see the two views, the robot's 9 values and the
    instruction only"""
    pretrain_backbone: bool = False
    """redo the shipped backbone inside the demo (`deltawam pretrain-backbone` with `backbone_stage`) and use it"""
    backbone_stage: BackboneStageConfig = field(default_factory=BackboneStageConfig)
    probe: bool = True
    """probe the backbone the policies use, and random init beside it (`deltawam probe`), for the report"""
    probe_stage: ProbeConfig = field(default_factory=lambda: ProbeConfig(fit_episodes=30, test_episodes=15))
    tokenizer_steps: int = 3000
    """DeltaTok training steps (`deltatok train` on the recorded frames); at 300 its token carried nothing (another
    pair's token decoded as well as the pair's own), at 3000 it does (docs/experiments/, 2026-12-17)"""
    tokenizer_batch: int = 16
    tokenizer_lr: float = 1e-3
    tokenizer_max_gap_s: float = 1.0
    """the longest gap between a training pair's two frames (`PairConfig.gap_max_s`); the held-out pairs keep 1/3 s.
    Pairs up to 1 s apart hold changes the decoder cannot guess from the previous frame, so the token learns to carry
    them: on run v7's frames another pair's token costs 1.90 x the pair's own error, against 1.03 x at 1/3 s, and
    2.62 x once no pairs start from black (3000 steps; docs/experiments/, 2026-12-22)"""
    tokenizer_eval_pairs: int = 256
    """held-out pairs DeltaTok is scored on (`deltatok eval`) against copy-previous and another pair's token"""
    world_steps: int = 1500
    """DeltaWorld training steps (`deltawam train world`, from scratch). At 300 it ignored the instruction (another
    clip's moved its forecast tokens 0.1% at +6), at 1500 it reads it (+19%) and its margin over copy-last grows at
    every horizon (mean of 8, +2: 13.4 -> 25.6%); 3000 adds nothing (256 held-out clips; docs/experiments/,
    2026-12-25). The world trains on cached tokens: 1500 steps cost about a minute more than 300"""
    world_batch: int = 16
    world_candidates: int = 16
    """Best-of-Many K"""
    world_lr: float = 1e-3
    rgb_head_steps: int = 2000
    """DINO-to-RGB head training steps (`deltatok train-rgb` on the recorded frames), to show DeltaWorld's forecasts
    as pictures; 0: no head, feature metrics only"""
    rgb_head_batch: int = 8
    rgb_head_eval_frames: int = 64
    """held-out frames the head's PSNR is measured on"""
    policy_steps: int = 6000
    """Action DiT training steps per policy and cycle (`deltawam train policy`, DeltaWorld frozen)"""
    policy_cycles: int = 2
    """training cycles per policy: each one `policy_steps` that warm up and cool down, each after the first from the
    weights of the one before (a warm restart, SGDR) on fresh batches and world noise. Measured on run v4: DeltaWAM
    34/50 after one cycle, 47/50 after two (held-out seed 7, 8 futures per query)"""
    policy_batch: int = 32
    policy_lr: float = 1e-3
    policy_cooldown: float = 0.5
    """share of `policy_steps`, at the end, over which the rate falls linearly to zero: the grasp needs the precision
    (measured on 400 episodes: 5/20 successes after 8000 steps at a constant rate, 8/20 after 2000 more cooling down;
    held-out action error 0.094 -> 0.053)"""
    policy_rollouts: int = 2
    """DeltaWorld branches per training sample (the paper: 8; with 4, the rollout took a fifth of a demo step)"""
    policy_p_oracle: float = 0.0
    """how often the DiT trains on DeltaWorld's best branch rather than a random one (`PolicyStageConfig.p_oracle`;
    the paper: a "reasonable" share). At 0 it always trains on a random branch, as it acts: measured on run v6's prefix,
    three seeds each, DeltaWAM 130/150 at 0 against 111/150 at 0.5, wrong pads 8 against 17 (docs/experiments/,
    2026-12-18)"""
    trials: int = 50
    """closed-loop episodes per policy"""
    seeds: int = 1
    """training seeds per policy (seed, seed + 1, ...), each trained and evaluated on the same episodes; the report
    gives each seed's success, their mean and the pooled interval"""
    robustness: tuple[str, ...] = FAMILIES
    """perturbation families of `deltawam_envs` (`deltawam eval --perturbation`; by default all seven, LIBERO-Plus's
    dimensions) DeltaWAM and current-DINO-only are also evaluated under, at `severity`; () for none"""
    robustness_trials: int = 20
    severity: float = 0.5
    eval_seed: int = 7
    """evaluation episodes are seeded from this; the training episodes use seeds 0 .. episodes-1"""
    workers: int = 2
    """0: everything runs in this process; n: the policy trainings and the evaluation episodes run in n spawned
    processes side by side (one per core)"""
    max_steps: int | None = None
    """None: the task's limit (150 steps)"""
    videos: int = 2
    """rollout videos per policy"""
    ablations: bool = False
    """also the paper's analysis (section 4): the decoded-future-DINO policy, and the main policy at `sweep` steps"""
    decoded_future: bool = True
    """with --ablations: also train and evaluate the decoded-future-DINO policy (by far the slowest stage: its memory
    holds every decoded future map, and each training sample decodes them)"""
    sweep: tuple[int, ...] = (0, 2, 4, 6)
    """future steps per view at test time for the sweep"""
    sweep_trials: int | None = None
    """episodes per sweep point; None: `trials` (the point at the trained steps is the main evaluation either way)"""
    device: str = "cpu"
    threads: int = 1
    """torch threads in this process; 0: torch's default (one per core). The models are tiny, and on a machine that
    other jobs load, two spinning OpenMP threads per process can be many times slower than one"""
    seed: int = 0

    def __post_init__(self) -> None:
        for name in COUNTS:
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.model.tokenizer or self.model.world:
            raise ValueError("the demo trains its own tokenizer and world model: leave --model.tokenizer and "
                             "--model.world empty")  # fmt: skip
        if not 0 <= self.policy_cooldown <= 1:
            raise ValueError(f"policy_cooldown is a share of policy_steps, in [0, 1]; got {self.policy_cooldown}")
        bad = [s for s in self.sweep if not 0 <= s <= self.model.future_steps]
        if self.ablations and bad:  # before the policies train, not after
            raise ValueError(f"--sweep steps are 0..{self.model.future_steps} (the trained future steps); got {bad}")
        # The state's width is the simulator's, never a choice: the robot's 9 values, then the object state if asked.
        width = PickPlaceEnv.state_width(self.object_state)
        if self.model.state_dim not in (WAMConfig.state_dim, width):
            raise ValueError(f"the state width is the simulator's ({width} values here): leave --model.state-dim "
                             f"unset, got {self.model.state_dim}")  # fmt: skip
        self.model = dataclasses.replace(self.model, state_dim=width)

    @classmethod
    def paper(cls) -> Self:
        """The default demo (the README's first command): about 65 minutes on 2 CPU cores (run v10: 64),
        half of them the two policies' training side by side."""
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        """A smoke run of every stage in about a minute (the end-to-end test): results mean nothing."""
        return cls(
            out="runs/demo-tiny",
            model=dataclasses.replace(demo_model(32, BackboneConfig.tiny()), dit_width=32, dit_depth=1, dit_heads=2),
            episodes=3,
            heldout_episodes=2,
            prediction_clips=4,
            tokenizer_steps=4,
            tokenizer_eval_pairs=16,
            tokenizer_batch=4,
            world_steps=4,
            world_batch=2,
            world_candidates=2,
            rgb_head_steps=4,
            rgb_head_batch=2,
            rgb_head_eval_frames=4,
            policy_steps=4,
            policy_batch=4,
            policy_rollouts=2,
            trials=2,
            workers=0,
            max_steps=12,
            videos=1,
            sweep=(0, 6),
            robustness=("lighting",),
            robustness_trials=1,
            backbone_stage=BackboneStageConfig.tiny(),
            probe_stage=ProbeConfig.tiny(),
        )
