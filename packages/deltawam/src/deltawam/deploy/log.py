"""The deployment's MCAP log: robot-piper's recorder (CAN, joint state, commands, TF, cameras, /log) plus the policy's
topics, and each query's predicted future as pictures.

- `/deltawam/query` (`deltawam.Query`), per query: the control step of its observation, the step the chunk was ready
  at, the latency (capture to chunk), the query's and the observing's compute, per stage, the chunk in dataset units;
- `/deltawam/action` (`deltawam.Action`), per control step: the ensembled policy action, the raw and the safe joint
  and gripper targets with the clamps, the ages and weights of the chunks in the ensemble, whether it was sent;
- `/deltawam/future/compressed` (`foxglove.CompressedImage`), per query: a row per camera with the model's input
  frame, its DINO map and the decoded predicted maps of each future step, PCA to RGB;
- `/deltawam/future_rgb/compressed` (`foxglove.CompressedImage`), per query with `--rgb-head`: the same rows drawn
  as pictures by the DINO-to-RGB head (the input frame, the current map through the head, each predicted future);
- `/deltawam/observation/<camera>/compressed` (`foxglove.CompressedImage`): the square frames the model was given.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import torch
from deltawam_common.visualize import FeaturePCA, image_grid
from mcap.well_known import MessageEncoding, SchemaEncoding
from robot_piper.cameras import encode_jpeg
from robot_piper.foxglove_schemas import CLAMP, SCHEMAS
from robot_piper.recorder import McapRecorder, _stamp

NUMBERS = {"type": "array", "items": {"type": "number"}}
DEPLOY_SCHEMAS: dict[str, dict] = {
    "deltawam.Query": {
        "title": "deltawam.Query",
        "type": "object",
        "properties": {
            "query": {"type": "integer"},
            "step": {"type": "integer", "description": "control step of the observation the chunk was predicted from"},
            "ready_step": {"type": "integer", "description": "control step at which the chunk was ready"},
            "latency_s": {"type": "number", "description": "capture of the observation to chunk ready"},
            "query_s": {"type": "number", "description": "the query itself: context, world, memory, DiT"},
            "observe_s": {"type": "number", "description": "observing the frames since the last query"},
            "stages_s": {
                "type": "object",
                "description": "seconds per stage of the query",
                "properties": {
                    k: {"type": "number"} for k in ("backbone", "encoder", "context", "world", "memory", "dit")
                },  # fmt: skip
            },
            "chunk": {
                "type": "array",
                "items": {"type": "object", "properties": {"action": NUMBERS}},
                "description": "the H actions of the chunk, dataset units (an array of objects: Foxglove reads no "
                "array of arrays)",
            },
        },
    },
    "deltawam.Action": {
        "title": "deltawam.Action",
        "type": "object",
        "properties": {
            "step": {"type": "integer"},
            "action": {**NUMBERS, "description": "ensembled policy action, dataset units"},
            "joints_raw": {**NUMBERS, "description": "rad"},
            "joints_safe": {**NUMBERS, "description": "rad, after the safety layer's limits and slew"},
            "gripper_raw_m": {"type": "number"},
            "gripper_safe_m": {"type": "number"},
            "clamps": {"type": "array", "items": CLAMP},
            "chunk_ages": {"type": "array", "items": {"type": "integer"}},
            "chunk_weights": NUMBERS,
            "sent": {"type": "boolean", "description": "false in --dry-run"},
        },
    },
}


class DeployRecorder(McapRecorder):
    """robot-piper's McapRecorder (one writer thread, Foxglove schema names) that also knows the deltawam schemas."""

    def _channel(self, topic: str, schema: str) -> int:
        if topic not in self._channels:
            if schema not in self._schema_ids:
                data = json.dumps({**SCHEMAS, **DEPLOY_SCHEMAS}[schema]).encode()
                self._schema_ids[schema] = self._writer.register_schema(schema, SchemaEncoding.JSONSchema, data)
            self._channels[topic] = self._writer.register_channel(topic, MessageEncoding.JSON, self._schema_ids[schema])
        return self._channels[topic]

    def picture(self, topic: str, image_rgb: np.ndarray, t_ns: int, frame_id: str) -> None:
        payload = {"timestamp": _stamp(t_ns), "frame_id": frame_id, "format": "jpeg"}
        import base64

        payload["data"] = base64.b64encode(encode_jpeg(image_rgb)).decode("ascii")
        self.message(topic, "foxglove.CompressedImage", payload, t_ns)


class FuturePictures:
    """What the policy expects to happen, as one picture per query: a row per camera with the input frame, its DINO
    map and the decoded predicted maps of each future step, all through one PCA fitted on the first query's maps
    (so a colour means the same feature in every picture of the run)."""

    def __init__(self, cameras: tuple[str, ...], dt_s: float, side_px: int = 128, rgb_head=None):
        self.cameras, self.dt_s, self.side_px, self.rgb_head = cameras, dt_s, side_px, rgb_head
        self.pca: FeaturePCA | None = None

    def render(self, frames_vhw3: list[np.ndarray], now_vnd: torch.Tensor, future_lvnd: torch.Tensor | None):
        """frames (V of (R, R, 3) uint8), current maps (V, N, D), decoded future maps (L, V, N, D) or None."""
        v, n, _ = now_vnd.shape
        side = int(round(n**0.5))
        if side * side != n:
            raise ValueError(f"{n} patches per view is not a square grid")
        if self.pca is None:
            self.pca = FeaturePCA.fit(now_vnd.reshape(-1, now_vnd.shape[-1]))
        scale = max(1, self.side_px // side)
        steps = 0 if future_lvnd is None else future_lvnd.shape[0]
        rows = []
        for i in range(v):
            cell = side * scale
            frame = cv2.resize(np.asarray(frames_vhw3[i]), (cell, cell), interpolation=cv2.INTER_AREA)
            row = [frame, self.pca.rgb(now_vnd[i], (side, side), scale)]
            row += [self.pca.rgb(future_lvnd[k, i], (side, side), scale) for k in range(steps)]
            rows.append(row)
        labels = ["camera", "now (DINO)"] + [f"+{(k + 1) * self.dt_s:.2f} s" for k in range(steps)]
        return np.asarray(image_grid(rows, list(self.cameras), labels))

    def render_rgb(self, frames_vhw3: list[np.ndarray], now_vnd: torch.Tensor, future_lvnd: torch.Tensor | None):
        """The same rows drawn by the RGB head (None without one): the frame, the current map and each decoded
        predicted map as pictures."""
        if self.rgb_head is None:
            return None
        v, n, _ = now_vnd.shape
        grid, cell = (math.isqrt(n), math.isqrt(n)), self.side_px
        device = self.rgb_head.norm_weight.device

        def pictures(maps: torch.Tensor) -> np.ndarray:  # (..., N, D) -> (..., cell, cell, 3)
            rgb = self.rgb_head.decode(maps.to(device), grid).cpu().movedim(-3, -1).numpy()
            flat = [cv2.resize(p, (cell, cell), interpolation=cv2.INTER_AREA) for p in rgb.reshape(-1, *rgb.shape[-3:])]
            return np.stack(flat).reshape(*rgb.shape[:-3], cell, cell, 3)

        now = pictures(now_vnd)
        future = pictures(future_lvnd) if future_lvnd is not None else np.zeros((0, v, cell, cell, 3), np.uint8)
        rows = [[cv2.resize(np.asarray(frames_vhw3[i]), (cell, cell), interpolation=cv2.INTER_AREA), now[i],
                 *future[:, i]] for i in range(v)]  # fmt: skip
        labels = ["camera", "now (via head)"] + [f"+{(k + 1) * self.dt_s:.2f} s" for k in range(len(future))]
        return np.asarray(image_grid(rows, list(self.cameras), labels))
