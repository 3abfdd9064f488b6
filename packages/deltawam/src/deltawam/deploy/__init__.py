"""`deltawam deploy`: a DeltaWAM checkpoint on the AgileX PiPER (or the simulated one), with an MCAP log.

    deltawam deploy --robot piper --interface socketcan --channel can0 --checkpoint CKPT \\
        --camera front=0 --camera wrist=2 --hz 30 --instruction "put the bottle on the plate"
    deltawam deploy --robot piper-sim --checkpoint CKPT --duration-s 10          # rendered cameras, virtual CAN
    deltawam deploy ... --dry-run                                                # compute and log, send nothing
    deltawam deploy --robot piper-sim --checkpoint CKPT --lockstep               # a policy slower than --hz

An inference thread produces chunks while a control thread sends one action per step at `hz` (see loop.py); actions
are six absolute joint targets + the gripper opening, through robot_piper's `SafeArm` (see arm.py). Ctrl-C, an
exception or a late chunk leaves the arm enabled and held; the reason is on /log. The log (see log.py) opens in
Foxglove.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import tyro
from deltawam_common.checks import require_non_negative, require_positive
from robot_piper.safety import SafetyConfig

from deltawam.choices import Conditioning, Precision


@dataclass
class DeployConfig:
    checkpoint: str = ""  # a save_pretrained folder or hub id (PiPER: cameras front/wrist, state_dim 7, action_dim 7)
    robot: Literal["piper", "piper-sim"] = "piper-sim"  # piper-sim: the simulated arm on a virtual CAN bus
    interface: str = "socketcan"  # python-can interface of a real arm
    channel: str = "can0"
    camera: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """NAME=SOURCE per policy camera (an OpenCV index or path; `render` draws the simulated arm); piper-sim with no
    camera given renders every camera (front: the arm from the front; any other name: a wrist view)"""
    camera_width: int = 640
    camera_height: int = 480
    hz: float = 30.0  # control rate; must be the checkpoint's fps (its context frames are `stride` steps apart)
    instruction: str = "pick up the bottle and put it on the plate"
    duration_s: float = 0.0  # 0: until Ctrl-C
    dry_run: bool = False  # compute and log actions, send nothing (the arm is not enabled)
    log: str = ""  # MCAP file; empty: runs/deploy/<UTC time>.mcap
    conditioning: Conditioning | None = None  # None: the checkpoint's
    future_steps: int | None = None  # None: the checkpoint's
    device: str = "auto"  # auto: cuda if available
    precision: Precision = "fp32"  # bf16: autocast; bf16-weights: bf16-resident weights too (CUDA)
    compile: bool = False  # torch.compile every transformer block (the warm-up query pays for it, before the arm moves)
    graph: bool = False  # the whole query compiled as one graph instead (a CUDA graph on CUDA); paid at warm-up too
    seed: int = 0  # sampling noise of the policy
    speed_pct: int = 50  # firmware speed once enabled
    max_speed_rad_s: float = 1.0  # per joint, enforced by the safety layer on the stream of targets
    gripper_effort_nm: float = 1.0
    feedback_timeout_s: float = SafetyConfig.feedback_timeout_s
    """joint feedback older than this: the safety layer holds and refuses commands"""
    stop_after_s: float = SafetyConfig.stop_after_s  # joint feedback silent this long: the safety layer quick-stops
    lockstep: bool = False
    """piper-sim only: each control step ends once the policy has taken in its observation and answered the query
    due at it, so a policy slower than --hz still drives the simulated arm and no chunk is late; --duration-s then
    counts steps of 1/hz (a real arm would stand still at every query: refused)"""
    first_chunk_timeout_s: float = 30.0
    pictures_every: int = 1  # log the predicted future as a picture every N queries; 0: never
    rgb_head: str = ""
    """a DINO-to-RGB head for the checkpoint's backbone (a `deltatok train-rgb` folder, or official weights such as
    Amazon-FAR/rgb-head-imagenet): the predicted futures are then also logged as RGB pictures"""
    state_hz: float = 50.0  # joint state / TF samples in the log

    def __post_init__(self) -> None:
        # Refused where the config is built, before a camera opens or the arm is enabled: a zero rate would kill a
        # thread (1 / hz), a negative count or size would run and mean nothing.
        require_positive(self, "hz", "state_hz", "first_chunk_timeout_s", "max_speed_rad_s", "feedback_timeout_s",
                         "stop_after_s")  # fmt: skip
        self.safety()  # what the safety layer itself refuses (a speed out of the firmware's range)
        if self.compile and self.graph:
            raise ValueError("--compile (every block) and --graph (the whole query) are two ways to compile: pick one")
        if self.lockstep and self.robot != "piper-sim":
            raise ValueError("--lockstep waits for the policy at every step: a real arm would stand still at each "
                             "query; it runs on --robot piper-sim only")  # fmt: skip
        require_non_negative(self, "duration_s", "until Ctrl-C")
        for name in ("camera_width", "camera_height"):
            if getattr(self, name) < 16:
                raise ValueError(f"--{name.replace('_', '-')} must be at least 16 pixels, got {getattr(self, name)}")
        if self.pictures_every < 0:
            raise ValueError(f"--pictures-every must be >= 0 (0: never), got {self.pictures_every}")
        if self.rgb_head and not self.pictures_every:
            raise ValueError("--rgb-head draws the logged pictures: it needs --pictures-every >= 1")

    def safety(self) -> SafetyConfig:
        """The safety layer's settings (checked when built: a bad limit fails before a camera opens)."""
        return SafetyConfig(speed_pct=self.speed_pct, max_speed_rad_s=self.max_speed_rad_s,
                            feedback_timeout_s=self.feedback_timeout_s, stop_after_s=self.stop_after_s)  # fmt: skip

    @classmethod
    def paper(cls) -> DeployConfig:
        """The paper's real-robot setup: the PiPER over CAN at 30 Hz (give --camera front=DEV --camera wrist=DEV)."""
        return cls(robot="piper")

    @classmethod
    def tiny(cls) -> DeployConfig:
        """The simulated arm with rendered cameras, 5 s, on the CPU."""
        return cls(robot="piper-sim", duration_s=5.0, device="cpu", camera_width=160, camera_height=120)


def cameras_of(config: DeployConfig, names: tuple[str, ...]) -> dict[str, str]:
    """Policy camera -> source."""
    given = {}
    for spec in config.camera:
        name, sep, source = spec.partition("=")
        if not sep or not name or not source:
            raise ValueError(f"--camera takes NAME=SOURCE (e.g. front=0, wrist=/dev/video2), got {spec!r}")
        given[name] = source
    if not given and config.robot == "piper-sim":
        given = dict.fromkeys(names, "render")
    missing, extra = [n for n in names if n not in given], [n for n in given if n not in names]
    if missing or extra:
        raise ValueError(f"the policy's cameras are {list(names)}; --camera gave {sorted(given)} (give exactly "
                         f"NAME=SOURCE for each)")  # fmt: skip
    if config.robot == "piper" and "render" in given.values():
        raise ValueError("render cameras draw the simulated arm; a real arm needs real cameras")
    return given


def deploy(config: DeployConfig, policy=None) -> dict:
    """Run the policy on the arm until the duration ends, Ctrl-C, a late chunk or an error; returns a summary.
    Errors are raised after the arm is held and the reason logged. `policy`: an `OnlinePolicy` to use instead of
    loading `config.checkpoint` (tests)."""
    from .run import run

    return run(config, policy)


__all__ = ["DeployConfig", "cameras_of", "deploy"]
