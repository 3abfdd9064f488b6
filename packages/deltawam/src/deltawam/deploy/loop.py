"""The two threads of a deployment.

Control thread, at the fixed rate `hz` (absolute schedule): every step it takes an observation (latest camera frames,
measured joints and gripper) and hands it to the inference thread, adds the chunks that have arrived to the timeline,
and sends the ensembled action for this step through the safety layer. It never waits for the policy: chunks overlap
(a query every `execute` steps, H-step chunks), so the next chunk arrives while the current one still covers the
step, and the arm moves without stopping at chunk boundaries.

Inference thread: feeds every step's observation to the policy in order (one backbone + encoder pass per frame, so the
context frames keep their spacing even when a query took several steps), records the action executed at the step
before, and queries once `execute` steps have passed since its last query; if observations are waiting when a query
is due, it observes them first and queries on the newest. Each chunk carries the step of its observation; the
timeline places it there. The policy must keep up with the rate: a query whose chunk no longer covers the current
step is a late chunk.

Lockstep (`--lockstep`, the simulated arm only): a step lasts at least one period and ends once the inference thread
has taken in its observation and answered the query due at it, so steps rather than seconds pace the loop: a policy
slower than the rate still drives the simulated arm, every chunk arrives one step after its observation, and the
duration counts steps of 1/hz. A real arm would stand still at every query, so it is refused there.

Stopping: the end of `duration_s`, Ctrl-C, an exception in either thread (the policy, the safety layer refusing a
command, the cameras), or a late chunk (a step no chunk covers) ends the loop; the arm is then held at its last safe
target (`SafeArm.hold`, never disabled) and the reason is logged on /log.
"""

from __future__ import annotations

import copy
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field

import numpy as np
import torch

from . import DeployConfig
from .arm import PiperIO
from .log import DeployRecorder, FuturePictures
from .timeline import ChunkTimeline, LateChunk


class ToUnits:
    """Normalised actions -> dataset units through a CPU copy of the policy's normaliser (so the control thread never
    waits on the accelerator)."""

    def __init__(self, normalizer: torch.nn.Module):
        self.normalizer = copy.deepcopy(normalizer).cpu()

    @torch.no_grad()
    def __call__(self, normalised: np.ndarray) -> np.ndarray:
        actions = torch.from_numpy(np.asarray(normalised, dtype=np.float32))
        return self.normalizer.unnormalize_actions(actions).numpy()


@dataclass
class StepRecord:
    step: int
    t_ns: int
    observation: dict
    executed: np.ndarray | None  # the action executed at step - 1 (dataset units); None when nothing was
    captured_ns: dict[str, int]  # capture time of each camera's frame: the stamp of the pictures made from them


@dataclass
class Chunk:
    step: int  # control step of the observation it was predicted from
    actions: np.ndarray  # (H, A), normalised (the executor's units)


@dataclass
class Stop:
    reason: str = ""
    level: str = "info"
    error: BaseException | None = None
    event: threading.Event = field(default_factory=threading.Event)

    def set(self, reason: str, level: str = "info", error: BaseException | None = None) -> None:
        if not self.event.is_set():  # the first reason wins
            self.reason, self.level, self.error = reason, level, error
            self.event.set()


class InferenceWorker(threading.Thread):
    def __init__(self, policy, recorder: DeployRecorder, pictures: FuturePictures | None, pictures_every: int,
                 current_step, stop: Stop):  # fmt: skip
        super().__init__(name="deltawam-inference", daemon=True)
        self.policy, self.recorder, self.pictures, self.pictures_every = policy, recorder, pictures, pictures_every
        self.current_step, self.stop = current_step, stop
        self.inbox: queue.Queue[StepRecord] = queue.Queue()
        self.outbox: queue.Queue[Chunk] = queue.Queue()
        self.execute = policy.model.config.execute
        self.to_units = ToUnits(policy.model.normalizer)
        self.queries = 0
        self.observe_s = 0.0  # observing (backbone + encoder per frame) since the last query
        self.latencies: list[float] = []
        self.taken = -1  # the newest step observed, with the query due at it answered
        self._progress = threading.Condition()

    def wait_for(self, step: int) -> None:
        """Blocks until the thread has taken in `step` or the run stops (lockstep)."""
        with self._progress:
            while self.taken < step and not self.stop.event.is_set():
                self._progress.wait(0.05)

    def _took(self, step: int) -> None:
        with self._progress:
            self.taken = step
            self._progress.notify_all()

    def run(self) -> None:
        try:
            self._loop()
        except BaseException as e:  # the control thread holds the arm and reports it
            self.stop.set(f"inference failed: {type(e).__name__}: {e}\n{traceback.format_exc(limit=6)}", "error", e)

    def _observe(self, rec: StepRecord) -> None:
        if rec.executed is not None:
            self.policy.record_executed(rec.executed)
        self.policy.observe(rec.observation)

    def _loop(self) -> None:
        next_query = None
        while not self.stop.event.is_set():
            try:
                rec = self.inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            tick = time.perf_counter()
            self._observe(rec)
            self.observe_s += time.perf_counter() - tick
            if next_query is None:
                next_query = rec.step
            if rec.step < next_query:
                self._took(rec.step)
                continue
            tick = time.perf_counter()
            for _ in range(self.inbox.qsize()):  # due: catch up to the newest observation waiting now, then query
                rec = self.inbox.get_nowait()
                self._observe(rec)
            tock = time.perf_counter()
            self.observe_s += tock - tick
            chunk = self.policy.query().float().cpu().numpy()  # normalised (H, A)
            query_s = time.perf_counter() - tock
            self.outbox.put(Chunk(rec.step, chunk))
            ready_ns = time.time_ns()
            next_query = rec.step + self.execute
            self._log(rec, chunk, query_s, ready_ns)
            self.observe_s = 0.0
            self.queries += 1
            self._took(rec.step)

    def _log(self, rec: StepRecord, chunk: np.ndarray, query_s: float, ready_ns: int) -> None:
        q = self.policy.last_query
        latency = (ready_ns - rec.t_ns) / 1e9
        self.latencies.append(latency)
        units = self.to_units(chunk)
        self.recorder.message(
            "/deltawam/query",
            "deltawam.Query",
            {
                "query": self.queries,
                "step": rec.step,
                "ready_step": int(self.current_step()),
                "latency_s": latency,
                "query_s": query_s,
                "observe_s": self.observe_s,
                "stages_s": {k: float(v) for k, v in q.get("latency_s", {}).items()},
                "chunk": [{"action": a} for a in units.tolist()],
            },
            ready_ns,
        )
        if self.pictures is None or self.queries % self.pictures_every:
            return
        cameras = self.policy.model.config.cameras
        frames = [rec.observation[c] for c in cameras]
        for c, frame in zip(cameras, frames, strict=True):  # at the capture time, beside the camera's own frame
            self.recorder.picture(f"/deltawam/observation/{c}/compressed", frame, rec.captured_ns[c], c)
        now = self.policy.features[-1].float().cpu()  # (V, N, D) the current maps (the DiT's anchor)
        future = q.get("future_features")  # (L, V, N, D), decoded by the policy (decode_future=True)
        future = None if future is None else future.float()
        captured = min(rec.captured_ns.values())
        self.recorder.picture("/deltawam/future/compressed", self.pictures.render(frames, now, future), captured,
                              "future")  # fmt: skip
        drawn = self.pictures.render_rgb(frames, now, future)
        if drawn is not None:
            self.recorder.picture("/deltawam/future_rgb/compressed", drawn, captured, "future_rgb")


def control_loop(io: PiperIO, timeline: ChunkTimeline, worker: InferenceWorker, recorder: DeployRecorder,
                 config: DeployConfig, stop: Stop, step_counter: list[int]) -> dict:  # fmt: skip
    """Runs until `stop` is set (it sets it itself at the end of `duration_s`, on a late chunk or an error)."""
    period = 1.0 / config.hz
    start = time.monotonic()
    executed: np.ndarray | None = None
    counts = {"steps": 0, "actions": 0, "overruns": 0, "waiting_steps": 0}
    first_wait_logged = False
    step = 0
    try:
        while not stop.event.is_set():
            step_start = time.monotonic()
            elapsed = step / config.hz if config.lockstep else step_start - start
            if config.duration_s > 0 and elapsed >= config.duration_s:
                stop.set(f"duration {config.duration_s:g} s reached")
                break
            step_counter[0] = step
            observation = io.observation(config.instruction)
            worker.inbox.put(StepRecord(step, time.time_ns(), observation, executed, io.captured_ns))
            while True:
                try:
                    chunk = worker.outbox.get_nowait()
                except queue.Empty:
                    break
                if not timeline.add(chunk.actions, chunk.step, step) and not timeline.started:
                    recorder.log("warning", f"first chunk (step {chunk.step}) arrived at step {step}, too late to "
                                 "cover any step: waiting for the next", "deltawam.deploy")  # fmt: skip
            if not timeline.started:
                counts["waiting_steps"] += 1
                executed = None
                if not first_wait_logged:
                    recorder.log("info", "waiting for the first chunk: the arm holds its measured position",
                                 "deltawam.deploy")  # fmt: skip
                    first_wait_logged = True
                if elapsed > config.first_chunk_timeout_s:
                    stop.set(f"no chunk within {config.first_chunk_timeout_s:g} s of the start", "error")
                    break
            else:
                try:
                    normalised, weights = timeline.action(step)
                except LateChunk as e:
                    stop.set(f"late chunk: {e}", "error")
                    break
                action = worker.to_units(normalised)
                sent = io.send(action, time.monotonic())
                executed = sent.action()
                counts["actions"] += 1
                recorder.message(
                    "/deltawam/action",
                    "deltawam.Action",
                    {
                        "step": step,
                        "action": action.tolist(),
                        "joints_raw": sent.joints_raw.tolist(),
                        "joints_safe": sent.joints_safe.tolist(),
                        "gripper_raw_m": sent.gripper_raw_m,
                        "gripper_safe_m": sent.gripper_safe_m,
                        "clamps": [c.__dict__ for c in sent.clamps],
                        "chunk_ages": [a for a, _ in weights],
                        "chunk_weights": [w for _, w in weights],
                        "sent": sent.sent,
                    },
                )
            counts["steps"] = step = step + 1
            # the absolute schedule; in lockstep at least one period (the simulated arm moves in real time)
            delay = (step_start + period if config.lockstep else start + step * period) - time.monotonic()
            if delay > 0:
                stop.event.wait(delay)
            else:
                counts["overruns"] += 1
            if config.lockstep:
                worker.wait_for(step - 1)
    except BaseException as e:
        stop.set(f"control failed: {type(e).__name__}: {e}\n{traceback.format_exc(limit=6)}", "error", e)
    counts["wall_s"] = time.monotonic() - start
    return counts
