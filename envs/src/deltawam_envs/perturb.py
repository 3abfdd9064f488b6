"""Built-in robustness perturbations: the seven dimensions of LIBERO-Plus, applied to any environment of the package.

Each family changes one thing by an amount that grows with ``severity`` in [0, 1] (0 = the clean scene exactly):
- ``camera``: the agentview camera shifts up to 15 cm and turns up to 15 degrees about a random axis;
- ``lighting``: every light and the headlight get brighter or darker by up to 3x, each light turns up to 45 degrees;
- ``robot_init``: the robot's joints start off their stored positions by Gaussian noise of up to ``robot_init_scale``
  (0.15 rad per LIBERO arm joint, 5 cm per built-in gantry axis) standard deviation;
- ``language``: the instruction the policy is given is rewritten (instructions.py: synonyms, a request, context);
- ``background``: the floor, walls and table change colour (each blended towards a random colour by ``severity``)
  and, with probability ``severity``, each textured one takes a random one of those surfaces' textures;
- ``noise``: every agentview image the policy sees is corrupted (corruptions.py: one of LIBERO-Plus's five blurs and
  fog per episode, drawn anew each step);
- ``layout``: every free object of the task starts moved ``severity`` x 10 cm in the table plane, in a random
  direction that keeps it inside the task's area and clear of the other objects (it stays put where none does).
The draw depends only on (seed, family), and for ``noise`` on the step, so an episode's perturbation is reproducible.
"""

import zlib
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from . import corruptions, instructions
from ._mujoco import mujoco

Family = Literal["camera", "lighting", "robot_init", "language", "background", "noise", "layout"]
FAMILIES = get_args(Family)
LAYOUT_SHIFT = 0.10  # m, at severity 1
LAYOUT_TRIES = 50  # directions tried per object before it stays where it was


@dataclass(frozen=True)
class LayoutSpace:
    """What the ``layout`` family may move and where (each environment's ``layout_space()``)."""

    qpos: list[int]  # qpos address of each movable object's free joint
    qvel: list[int]  # and its qvel address
    radius: np.ndarray  # (n,) radius of each object's footprint in the table plane
    obstacles: np.ndarray  # (k, 2) centres of fixed footprints the objects must stay clear of
    obstacle_radius: np.ndarray  # (k,)
    low: np.ndarray  # (2,) the box the objects' centres must stay in
    high: np.ndarray  # (2,)


@dataclass(frozen=True)
class Perturbation:
    family: Family
    severity: float = 0.5

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ValueError(f"unknown perturbation family {self.family!r}; valid: {', '.join(FAMILIES)}")
        if not 0.0 <= self.severity <= 1.0:
            raise ValueError(f"severity must be in [0, 1], got {self.severity}")

    def apply(self, env, seed: int | None) -> None:
        """Perturb the freshly reset scene of `env` (its simulator, or the instruction it gives the policy)."""
        model, data = env.mj_model_data()
        _RESET_EDITS[self.family](env, model, data, _originals(env, model), self._rng(seed), self.severity)
        mujoco.mj_forward(model, data)
        env.after_state_edit()

    def observe(self, obs: dict, seed: int | None, step: int) -> dict:
        """The observation the policy sees at `step` of the episode: `obs` itself, or (``noise``) a copy with the
        agentview image corrupted by the episode's corruption, drawn anew for (seed, step)."""
        if self.family != "noise" or self.severity == 0:
            return obs
        kind = corruptions.KINDS[self._rng(seed).integers(len(corruptions.KINDS))]
        return obs | {"agentview": corruptions.corrupt(obs["agentview"], kind, self.severity, self._rng(seed, step))}

    def _rng(self, seed: int | None, *more: int):
        return np.random.default_rng([0 if seed is None else seed, zlib.crc32(self.family.encode()), *more])


def _camera(env, model, data, base, rng, s):
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, env.agent_camera)
    model.cam_pos[cam] = base["cam_pos"][cam] + 0.15 * s * _unit(rng)
    model.cam_quat[cam] = _quat_mul(_axis_quat(_unit(rng), np.deg2rad(15.0) * s), base["cam_quat"][cam])


def _lighting(env, model, data, base, rng, s):
    factor = 3.0 ** (s * rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0))
    model.light_diffuse[:] = np.clip(base["light_diffuse"] * factor, 0, 1)
    model.light_ambient[:] = np.clip(base["light_ambient"] * factor, 0, 1)
    model.vis.headlight.diffuse[:] = np.clip(base["head_diffuse"] * factor, 0, 1)
    model.vis.headlight.ambient[:] = np.clip(base["head_ambient"] * factor, 0, 1)
    for i in range(model.nlight):
        r = _axis_quat(_unit(rng), np.deg2rad(45.0) * s)
        model.light_dir[i] = _rotate(r, base["light_dir"][i])


def _robot_init(env, model, data, base, rng, s):
    idx = env.robot_joint_qpos_indices()
    data.qpos[idx] += rng.normal(0.0, env.robot_init_scale * s, size=len(idx))
    data.qvel[:] = 0.0


def _language(env, model, data, base, rng, s):
    env.instruction = instructions.rewrite(env.instruction, s, rng)  # the task's own success check is untouched


def _background(env, model, data, base, rng, s):
    # A geom with a material shows the material's colour (times its texture); one without shows its own rgba.
    geoms = env.background_geoms()
    materials = sorted({int(m) for m in model.geom_matid[geoms] if m >= 0})
    plain = [g for g in geoms if model.geom_matid[g] < 0]
    rgb = mujoco.mjtTextureRole.mjTEXROLE_RGB
    textures = sorted({int(t) for t in base["mat_texid"][materials, rgb] if t >= 0})
    for m in materials:
        model.mat_rgba[m, :3] = (1 - s) * base["mat_rgba"][m, :3] + s * rng.uniform(0.1, 0.9, 3)
        swap, pick = rng.uniform(), rng.integers(max(1, len(textures)))
        has_texture = base["mat_texid"][m, rgb] >= 0
        model.mat_texid[m, rgb] = textures[pick] if has_texture and swap < s else base["mat_texid"][m, rgb]
    for g in plain:
        model.geom_rgba[g, :3] = (1 - s) * base["geom_rgba"][g, :3] + s * rng.uniform(0.1, 0.9, 3)


def _noise(env, model, data, base, rng, s):
    """Nothing at reset: `Perturbation.observe` corrupts the images of every observation."""


def _layout(env, model, data, base, rng, s):
    space = env.layout_space()
    xy = np.array([data.qpos[a : a + 2] for a in space.qpos]).reshape(-1, 2)
    clean = xy.copy()
    for i in range(len(xy)):
        for _ in range(LAYOUT_TRIES):
            candidate = clean[i] + LAYOUT_SHIFT * s * _unit(rng, 2)
            if _fits(space, clean, xy, i, candidate):
                xy[i] = candidate
                break
    for i, (a, v) in enumerate(zip(space.qpos, space.qvel, strict=True)):
        if not np.array_equal(xy[i], clean[i]):
            data.qpos[a : a + 2] = xy[i]
            data.qvel[v : v + 6] = 0.0


def _fits(space: LayoutSpace, clean: np.ndarray, placed: np.ndarray, i: int, p: np.ndarray) -> bool:
    """Object `i` may move to `p`: inside the box, and clear of every obstacle and other object, or, for a pair that
    already touched in the clean scene, no closer than it was (a bowl on a plate may slide off it, not into it)."""
    if np.any(p < space.low) or np.any(p > space.high):
        return False
    others = np.arange(len(placed)) != i
    centres = np.concatenate([space.obstacles, placed[others]])
    clean_centres = np.concatenate([space.obstacles, clean[others]])
    gap = np.concatenate([space.obstacle_radius, space.radius[others]]) + space.radius[i]
    allowed = np.minimum(gap, np.linalg.norm(clean_centres - clean[i], axis=1))
    return bool(np.all(np.linalg.norm(centres - p, axis=1) >= allowed))


_RESET_EDITS = {
    "camera": _camera,
    "lighting": _lighting,
    "robot_init": _robot_init,
    "language": _language,
    "background": _background,
    "noise": _noise,
    "layout": _layout,
}


def _originals(env, model) -> dict:
    # Every reset perturbs from the clean values, never from the previous episode's.
    if env.clean_model_values is None:
        env.clean_model_values = {
            "cam_pos": model.cam_pos.copy(),
            "cam_quat": model.cam_quat.copy(),
            "light_diffuse": model.light_diffuse.copy(),
            "light_ambient": model.light_ambient.copy(),
            "light_dir": model.light_dir.copy(),
            "head_diffuse": model.vis.headlight.diffuse.copy(),
            "head_ambient": model.vis.headlight.ambient.copy(),
            "geom_rgba": model.geom_rgba.copy(),
            "mat_rgba": model.mat_rgba.copy(),
            "mat_texid": model.mat_texid.copy(),
        }
    return env.clean_model_values


def _unit(rng, dim: int = 3) -> np.ndarray:
    v = rng.normal(size=dim)
    return v / np.linalg.norm(v)


def _axis_quat(axis, angle) -> np.ndarray:  # (w, x, y, z), MuJoCo's order
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * np.asarray(axis)])


def _quat_mul(a, b) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def _rotate(q, v) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, dtype=np.float64), q)
    return out
