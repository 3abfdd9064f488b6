"""`OnlinePolicy`: DeltaWAM in a control loop, one observation per control step.

Per view, ring buffers hold the DINO maps of the last (context - 1) * stride + 1 frames and the delta tokens
g(frame - stride, frame) of as many frames. A new frame costs one backbone pass (all views batched) and one encoder
pass (all views batched); the history is never recomputed. Every `execute` steps a query reads the context from the
buffers (plus one encoder pass for token 0 = g(black, first context frame), the clip convention DeltaWorld trains
with), samples ONE future from DeltaWorld, builds the DiT memory, computes its K/V once, and integrates 10 Euler steps.
action_dit's `ChunkExecutor` ensembles the overlapping chunks (age-decay 0.1: newer chunks weigh more), clips the arm
and thresholds the gripper, in normalised units; the action returned is in dataset units.

Before the episode's first frame there is nothing: the buffers start full of copies of the first frame (edge padding,
as the training samples pad with LeRobot's clamping), and the executed-action history starts empty (masked). A control
step that brought no frame (a remote client sends observations only now and then) is `hold`: the newest frame again,
so the buffers go on counting strides in control steps; `sources` says which step's frame each slot holds.
"""

import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, NamedTuple

import numpy as np
import torch
from action_dit import ChunkExecutor, ExecutorConfig

from deltawam.modeling_deltawam import DeltaWAM
from deltawam.precision import autocast, check_precision, compile_blocks, weights_dtype
from deltawam.processing import fit_resolution


@contextmanager
def eval_mode(model: torch.nn.Module) -> Iterator[None]:
    """`model` (every submodule) in eval mode inside, each module's own training flag restored on the way out: a
    query mid-training (LeRobot's select_action during lerobot-train) leaves the model as training found it."""
    training = [m for m in model.modules() if m.training]
    if not training:  # already in eval mode (eval, deploy): nothing to flip, nothing shared between threads to race on
        yield
        return
    model.eval()
    try:
        yield
    finally:
        for m in training:
            m.training = True


class OnlinePolicy:
    """`reset(instruction)`, then `select_action(observation)` (alias `act`) once per control step. Deploy-style use:
    `observe(observation)` once per control step (at `config.fps`: the buffers count strides in observed frames),
    `predict_chunk()` when a chunk is due, `record_executed(action)` for each executed action. Picklable (for
    `deltawam_envs.evaluate` workers). Every model call runs in eval mode (`eval_mode`); the model's own training
    flags are left as they were given.

    Sampling noise: `reset(instruction, seed)` seeds the episode's generator with `seed`; without one, episode e of
    this policy draws from (`self.seed`, e), so a policy's sequence of episodes is reproducible.

    Speed (the modes `deltawam bench` measures): `precision` "bf16" runs every model call under bf16 autocast over
    fp32 weights, "bf16-weights" also holds the weights in bf16 (CUDA only; casts `model` in place); `compile`
    compiles every transformer block in place (`precision.compile_blocks`; the first query pays for it); `graph`
    compiles the whole query instead, as one graph (`answer_query`; on CUDA replayed as a CUDA graph, each batch
    size captured on its first query)."""

    def __init__(self, model: DeltaWAM, seed: int = 0, decode_future: bool = False, precision: str = "fp32",
                 compile: bool = False, graph: bool = False):  # fmt: skip
        check_precision(precision, model.device)
        if compile and graph:
            raise ValueError("compile (every block) and graph (the whole query) are two ways to compile: pick one")
        self.model = model.to(dtype=weights_dtype(precision))
        self.seed = seed
        self.decode_future = decode_future  # keep the decoded future maps of each query in last_query (pictures)
        self.precision, self.compiled = precision, compile and compile_blocks(model) > 0
        self.graph = graph
        self.answer = query_graph() if graph else answer_query
        c = model.config
        self.span = (c.context - 1) * c.stride + 1  # frames the buffers hold
        self.executor = ChunkExecutor(
            ExecutorConfig(
                horizon=c.horizon,
                query_every=c.execute,
                decay=c.ensemble_decay,
                ensemble=c.ensemble,
                gripper_dims=c.gripper_dims,
            )
        )
        self.instruction: str | None = None
        self._generator: torch.Generator | None = None
        self.episode = -1
        self._clear()

    def _clear(self) -> None:
        self.features: deque[torch.Tensor] = deque(maxlen=self.span)  # (V, N, D) per frame, oldest first
        self.tokens: deque[torch.Tensor] = deque(maxlen=self.span)  # (V, D) per frame: g(frame - stride, frame)
        self.sources: deque[int] = deque(maxlen=self.span)  # per slot: the step (0 = the first) whose frame it holds
        self.executed: deque[torch.Tensor] = deque(maxlen=self.model.config.history)  # normalised (A,)
        self.state: torch.Tensor | None = None
        self.steps = 0  # frames observed this episode
        self.last_query: dict[str, Any] = {}
        self.observe_latency: dict[str, float] = {"backbone": 0.0, "encoder": 0.0}
        self._text = None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_generator"] = None  # torch generators do not pickle; reset() makes a new one
        state["answer"] = None  # a compiled function does not pickle either: compiled again where it is unpickled
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.answer = query_graph() if self.graph else answer_query

    # -- episode ---------------------------------------------------------------------------------------------------
    def reset(self, instruction: str, seed: int | None = None) -> None:
        """Start an episode: empty buffers, empty history, a fresh executor; the instruction is encoded once. `seed`
        (an int >= 0) fixes the episode's sampling noise: same seed, same observations -> same chunks."""
        if not isinstance(instruction, str):
            raise TypeError(f"instruction must be a string, got {type(instruction).__name__}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
        self._clear()
        self.executor.reset()
        self.instruction = instruction
        self.episode += 1
        episode_seed = self.seed * 1_000_003 + self.episode if seed is None else int(seed)
        self._generator = torch.Generator().manual_seed(episode_seed)
        with torch.no_grad(), eval_mode(self.model):
            self._text = self.model.encode_text([instruction])

    def _check_started(self) -> None:
        if self.instruction is None:
            raise RuntimeError("call reset(instruction) before the first observation")

    # -- per control step --------------------------------------------------------------------------------------------
    def frames_of(self, observation: dict) -> torch.Tensor:
        """uint8 (V, 3, R, R) from the observation's square camera images (S, S, 3), in config.cameras order
        (resized to R = config.resolution when S differs)."""
        c = self.model.config
        missing = [cam for cam in c.cameras if cam not in observation]
        if missing:
            raise KeyError(
                f"observation lacks camera(s) {missing}; it has {sorted(observation)}; the policy's cameras"
                f" are {list(c.cameras)} (config.cameras)"
            )
        images = []
        for cam in c.cameras:
            image = np.asarray(observation[cam])
            if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
                raise ValueError(f"camera {cam!r}: expected uint8 (R, R, 3), got {image.dtype} {image.shape}")
            if image.shape[0] != image.shape[1]:
                raise ValueError(
                    f"camera {cam!r} is {image.shape[0]}x{image.shape[1]}: crop it square (the policy runs at "
                    f"{c.resolution}x{c.resolution}; square images of another size are resized)"
                )
            images.append(fit_resolution(torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1), c.resolution))
        return torch.stack(images)

    def observe(self, observation: dict) -> None:
        """One new frame per view: one backbone pass and one encoder pass (all views batched)."""
        observe_all([self], [observation])

    def checked_state(self, observation: dict) -> np.ndarray:
        self._check_started()
        c = self.model.config
        state = np.asarray(observation["state"], dtype=np.float32).reshape(-1)
        if state.shape != (c.state_dim,) or not np.isfinite(state).all():
            raise ValueError(f"state must be {c.state_dim} finite floats, got shape {state.shape}")
        return state

    def push_frame(self, features: torch.Tensor, state: np.ndarray) -> torch.Tensor:
        """Append a frame's maps (V, N, D) and its state; returns the maps `stride` frames back, the first frame of
        its token (`push_token`)."""
        if not self.features:
            self.features.extend([features] * self.span)  # edge padding before the first frame
            self.sources.extend([self.steps] * self.span)
        self.features.append(features)
        self.sources.append(self.steps)
        self.state = torch.from_numpy(state)
        self.steps += 1
        return self.features[-1 - self.model.config.stride]

    def push_token(self, token: torch.Tensor) -> None:
        """Append the newest frame's token g(frame - stride, frame) (V, D); the first one pads the slots before it."""
        if not self.tokens:
            self.tokens.extend([token] * self.span)
        self.tokens.append(token)

    @torch.no_grad()
    def hold(self, steps: int) -> None:
        """`steps` control steps that brought no frame: each holds the newest frame in the buffers (as a camera that
        repeats its last image), with its token g(frame - stride, held frame); one encoder pass for all of them. More
        than `span` steps leave the same buffers as `span` do."""
        self._check_started()
        if not self.steps:
            raise RuntimeError("no observation yet: observe(observation) first")
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        n = min(steps, self.span)
        if n:
            c, m = self.model.config, self.model
            last = self.features[-1]
            frames = [*self.features, *[last] * n]
            prev = torch.stack([frames[len(self.features) + j - c.stride] for j in range(n)])  # (n, V, N, D)
            with eval_mode(m), autocast(m.device, self.precision):
                tokens = m.tokenize(prev, last.expand_as(prev)).float()  # (n, V, D)
            self.features.extend([last] * n)
            self.tokens.extend(tokens)
            self.sources.extend([self.sources[-1]] * n)
        self.steps += steps

    def context(self) -> tuple[torch.Tensor, torch.Tensor]:
        """From the buffers: context tokens (1, C, V, D) (token 0 = g(black, first context frame), encoded now) and
        the current maps (1, V, N, D)."""
        m = self.model
        picks = self.picks()
        tokens = torch.stack([self.tokens[p] for p in picks])  # (C, V, D)
        first = self.features[picks[0]]
        tokens[0] = m.tokenize(m.black().expand_as(first), first)
        return tokens[None], self.features[-1][None]

    def picks(self) -> list[int]:
        """The buffer slots of the context frames, oldest first: `stride` apart, the newest frame last."""
        c = self.model.config
        return [self.span - 1 - (c.context - 1 - i) * c.stride for i in range(c.context)]

    def query(self) -> torch.Tensor:
        """A normalised chunk (H, A) for the current step: `config.futures` sampled futures, the memory cache, Euler
        steps, the mean chunk."""
        return query_all([self])[0]

    def draw_noise(self, k: int, length: int) -> tuple[torch.Tensor | None, torch.Tensor]:
        """This episode's next noise, in the order a query draws it: DeltaWorld's (1, L, K, H) queries (None without
        a future), then the DiT's (K, H, A) starting noise."""
        c, m = self.model.config, self.model
        world = m.world.sample_noise(1, length, k, generator=self._generator) if m.uses_future else None
        dit = torch.randn((k, c.horizon, c.action_dim), generator=self._generator)
        return world, dit

    def history(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The executed actions (K, A), normalised, oldest first, left-padded, and their mask (K,)."""
        c, m = self.model.config, self.model
        k = len(self.executed)
        history = torch.zeros(c.history, c.action_dim, device=m.device)
        mask = torch.zeros(c.history, dtype=torch.bool, device=m.device)
        if k:
            history[c.history - k :] = torch.stack(list(self.executed)).to(m.device)
            mask[c.history - k :] = True
        return history, mask

    # -- the public surface ------------------------------------------------------------------------------------------
    def predict_chunk(self, observation: dict | None = None) -> np.ndarray:
        """A chunk (H, A) in dataset action units (observes `observation` first when given)."""
        if observation is not None:
            self.observe(observation)
        chunk = self.query()
        return self.model.unnormalize_actions(chunk).cpu().numpy().astype(np.float32)

    def record_executed(self, action) -> None:
        """An action (A,) in dataset units that was executed (deploy: the control thread executes)."""
        a = torch.as_tensor(np.asarray(action, dtype=np.float32)).reshape(-1)
        if a.shape != (self.model.config.action_dim,):
            raise ValueError(f"action must have {self.model.config.action_dim} values, got {tuple(a.shape)}")
        self.executed.append(self.model.normalize_actions(a).cpu())

    def select_action(self, observation: dict) -> np.ndarray:
        """Observe, query every `execute` steps, ensemble, post-process; records the action in the history and
        returns it (A,) in dataset units."""
        return select_actions([self], [observation])[0]

    act = select_action  # the deltawam_envs policy protocol


# -- B environments, one model: each policy keeps its own buffers, history, executor, instruction and noise ----------
def _same_model(policies: list[OnlinePolicy]) -> DeltaWAM:
    models = {id(p.model) for p in policies}
    if len(models) != 1:
        raise ValueError(f"the policies answer through {len(models)} models; batched calls need one")
    return policies[0].model


@torch.no_grad()
def observe_all(policies: list[OnlinePolicy], observations: list[dict]) -> None:
    """One frame per environment: one backbone pass and one encoder pass for all environments and views."""
    if len(policies) != len(observations):
        raise ValueError(f"{len(policies)} policies, {len(observations)} observations")
    m = _same_model(policies)
    states = [p.checked_state(o) for p, o in zip(policies, observations, strict=True)]
    frames = torch.cat([p.frames_of(o) for p, o in zip(policies, observations, strict=True)]).to(m.device)
    v = m.config.num_views
    first = policies[0]
    with eval_mode(m), autocast(m.device, first.precision):
        tick = time.perf_counter()
        features = m.features(frames).float().unflatten(0, (len(policies), v))  # (B, V, N, D) fp32 in the buffers
        tock = time.perf_counter()
        prevs = [p.push_frame(f, state) for p, f, state in zip(policies, features, states, strict=True)]
        tokens = m.tokenize(torch.stack(prevs), features).float()  # (B, V, D)
    latency = {"backbone": tock - tick, "encoder": time.perf_counter() - tock}
    for p, token in zip(policies, tokens, strict=True):
        p.push_token(token)
        p.observe_latency = latency


def futures_per_query(m: DeltaWAM) -> int:
    """K: the chunks each query samples and averages (`config.futures`): each on its own sampled future, or, without
    future conditioning, K draws of the DiT from the one memory, so that an ablation acts with the same ensemble."""
    return m.config.futures


class Query(NamedTuple):
    """What the device side of a query for B environments reads (a tuple of tensors: `torch.compile` takes it as
    graph inputs). K = `futures_per_query`."""

    context: torch.Tensor  # (B, C, V, D) delta tokens, the newest last
    anchor: torch.Tensor  # (B, V, N, D) the current DINO maps
    state: torch.Tensor  # (B, S) normalised
    history: torch.Tensor  # (B, K_a, A) executed actions, normalised
    history_mask: torch.Tensor  # (B, K_a) which of them exist
    text: tuple[torch.Tensor, torch.Tensor] | None  # the encoded instructions (B, S_t, E) and their mask
    world_noise: torch.Tensor | None  # DeltaWorld's (B, L, K, H); None without future conditioning
    dit_noise: torch.Tensor  # the DiT's initial noise (B * K, H, A)


def answer_query(m: DeltaWAM, x: Query, lap=None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The device side of a query for B environments, a function of tensors only: K futures each from one DeltaWorld
    rollout, the DiT's memory and K/V for each, the Euler steps, the mean of the K chunks (DeltaWorld's uncertainty
    and the DiT's).
    Returns the chunks (B, H, A) and the futures (B * K, L, V, D) or None. `lap(stage)`, when given, is called as
    each stage ends (eager timing; nothing inside may read the clock when it is compiled)."""
    c = m.config
    b, k = x.context.shape[0], futures_per_query(m)
    future = None
    if m.uses_future:
        times = torch.tensor([c.context_times()], device=m.device).expand(b, -1)
        future_times = torch.tensor([c.future_times(c.future_steps)], device=m.device).expand(b, -1)
        future = m.rollout(x.context, times, future_times, x.text, k, noise=x.world_noise).flatten(0, 1)
        if lap:
            lap("world")
    each = lambda t: None if t is None else t.repeat_interleave(k, dim=0)  # noqa: E731
    text = None if x.text is None else tuple(each(t) for t in x.text)
    memory = m.memory(each(x.anchor), future, each(x.state), each(x.history), text,
                      history_mask=each(x.history_mask))  # fmt: skip
    cache = m.precompute(memory)
    if lap:
        lap("memory")
    chunks = m.sample(cache, noise=x.dit_noise).unflatten(0, (b, k)).mean(1).float()
    if lap:
        lap("dit")
    return chunks, future


def query_graph():
    """`answer_query` compiled whole (`torch.compile`, fullgraph, static shapes, mode "reduce-overhead"): one graph
    with no break (the validation that reads the device is skipped while compiling; our inputs come from the buffers
    and the config), which on CUDA is captured as a CUDA graph into static buffers and replayed. Each batch size and
    instruction length compiles once."""
    return torch.compile(answer_query, fullgraph=True, dynamic=False, mode="reduce-overhead")


def query_inputs(policies: list[OnlinePolicy]) -> Query:
    """The host side of a query: `answer_query`'s inputs from each policy's buffers, history, state, instruction
    and noise (drawn in the order a lone query draws it), batched."""
    m = policies[0].model
    c, k = m.config, futures_per_query(m)
    contexts, anchors = zip(*(p.context() for p in policies), strict=True)
    noise = [p.draw_noise(k, c.future_steps) for p in policies]
    history, mask = (torch.stack(x) for x in zip(*(p.history() for p in policies), strict=True))
    return Query(
        context=torch.cat(contexts),
        anchor=torch.cat(anchors),
        state=m.normalize_state(torch.stack([p.state for p in policies]).to(m.device)),
        history=history,
        history_mask=mask,
        text=_padded([p._text for p in policies]),
        world_noise=torch.cat([n[0] for n in noise]).to(m.device) if m.uses_future else None,
        dit_noise=torch.cat([n[1] for n in noise]).to(m.device),
    )


@torch.no_grad()
def query_all(policies: list[OnlinePolicy]) -> list[torch.Tensor]:
    """A normalised chunk (H, A) per policy, in one pass of DeltaWorld and one of the DiT for all of them; each from
    its own buffers, history, instruction and noise, so each is the chunk that policy alone would answer."""
    m = _same_model(policies)
    for p in policies:
        p._check_started()
        if not p.steps:
            raise RuntimeError("no observation yet: observe(observation) first")
    b, k = len(policies), futures_per_query(m)
    first = policies[0]
    with eval_mode(m), autocast(m.device, first.precision):
        latency: dict[str, float] = dict(first.observe_latency)
        tick = time.perf_counter()
        inputs = query_inputs(policies)

        def lap(stage: str) -> None:
            nonlocal tick
            now = time.perf_counter()
            latency[stage], tick = now - tick, now

        lap("context")
        if first.answer is answer_query:
            chunks, future = answer_query(m, inputs, lap)
        else:  # compiled whole: one latency
            chunks, future = first.answer(m, inputs)
            chunks, future = chunks.clone(), None if future is None else future.clone()  # out of the graph's buffers
            lap("query")
    context, anchor = inputs.context, inputs.anchor
    for i, p in enumerate(policies):
        mine = None if future is None else future[i * k : (i + 1) * k]
        p.last_query = {
            "step": p.steps - 1,
            "context_steps": [p.sources[j] for j in p.picks()],
            "context_tokens": context[i].cpu(),
            "latency_s": latency,
            "batch": b,
            "future_tokens": None if mine is None else mine[0].cpu(),  # the first of its K futures
            "chunk": chunks[i].cpu(),
        }
        if p.decode_future and mine is not None:
            p.last_query["future_features"] = m.decode_future(mine[:1], anchor[i : i + 1])[0].cpu()  # (L, V, N, D)
    return list(chunks)


def _padded(texts: list) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The policies' encoded instructions (1, S_i, E) + masks, right-padded to one (B, S, E) batch."""
    if texts[0] is None:
        return None
    if len(texts) == 1:
        return texts[0]
    length = max(t[0].shape[1] for t in texts)
    tokens = torch.cat([torch.nn.functional.pad(t[0], (0, 0, 0, length - t[0].shape[1])) for t in texts])
    masks = torch.cat([torch.nn.functional.pad(t[1], (0, length - t[1].shape[1])) for t in texts])
    return tokens, masks


def select_actions(policies: list[OnlinePolicy], observations: list[dict]) -> list[np.ndarray]:
    """`select_action` for B environments: one batched observe, one batched query for those whose chunk is due."""
    observe_all(policies, observations)
    due = [p for p in policies if p.executor.needs_query]
    if due:
        for p, chunk in zip(due, query_all(due), strict=True):
            p.executor.add_chunk(chunk.cpu())
    out = []
    for p in policies:
        action = p.executor.step()  # normalised, clipped / thresholded
        p.executed.append(action.clone())
        out.append(p.model.unnormalize_actions(action).cpu().numpy().astype(np.float32))
    return out
