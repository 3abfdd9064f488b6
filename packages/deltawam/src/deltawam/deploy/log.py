"""The deployment's MCAP log: robot-piper's recorder (CAN, joint state, commands, TF, cameras, /log) plus the policy's
topics, and each query's predicted future as pictures.

- `/deltawam/query` (`deltawam.Query`), per query: the control step of its observation, the step the chunk was ready
  at, the latency (capture to chunk), the query's and the observing's compute, per stage, the chunk in dataset units;
- `/deltawam/action` (`deltawam.Action`), per control step: the ensembled policy action, the raw and the safe joint
  and gripper targets with the clamps, the ages and weights of the chunks in the ensemble, whether it was sent;
- `/deltawam/future/compressed` (`foxglove.CompressedImage`), per query: a row per camera with the model's input
  frame, its DINO map and the decoded predicted maps of each future step, PCA to RGB;
- `/deltawam/observation/<camera>/compressed` (`foxglove.CompressedImage`): the square frames the model was given.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import torch
from deltatok.visualize import FeaturePCA, image_grid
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

    def __init__(self, cameras: tuple[str, ...], dt_s: float, side_px: int = 128):
        self.cameras, self.dt_s, self.side_px = cameras, dt_s, side_px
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
