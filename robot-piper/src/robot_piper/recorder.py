"""MCAP recording of a PiPER session with Foxglove schema names (JSON encoding), written by one thread.

The mcap Writer is not thread-safe, so every producer (receive thread, control loop, cameras) only enqueues; a full
queue drops (and counts) rather than blocking the control loop. Timestamps are integer nanoseconds (time.time_ns).
"""

from __future__ import annotations

import base64
import json
import math
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from .dh import quat_from_matrix
from .foxglove_schemas import LOG_LEVELS, SCHEMAS
from .limits import JOINT_NAMES
from .state import Snapshot

TOPICS = {
    "/piper/can/rx": "piper.CanFrame",
    "/piper/can/tx": "piper.CanFrame",
    "/piper/joint_state": "piper.JointState",
    "/piper/status": "piper.Status",
    "/piper/command": "piper.Command",
    "/piper/ik": "piper.IK",
    "/tf": "foxglove.FrameTransforms",
    "/piper/target_pose": "foxglove.PoseInFrame",
    "/log": "foxglove.Log",
    "/robot_description": "std_msgs/String",
}


def finite(value):
    """`value` with every NaN or infinity as null: JSON has neither, and Foxglove's reader rejects the message."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


@dataclass(frozen=True)
class RecorderConfig:
    queue_size: int = 100_000
    chunk_size: int = 256 * 1024  # small chunks: a crash before finish() loses less (`mcap recover` salvages)


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _pose(T: np.ndarray) -> dict:
    x, y, z, w = quat_from_matrix(T[:3, :3])
    p = T[:3, 3]
    return {
        "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
        "orientation": {"x": x, "y": y, "z": z, "w": w},
    }


class McapRecorder:
    def __init__(self, path: str | Path, config: RecorderConfig | None = None):
        self.path = Path(path)
        self.config = config or RecorderConfig()
        self.dropped = 0
        self.written: dict[str, int] = {}
        self._file = self.path.open("wb")
        self._writer = Writer(self._file, chunk_size=self.config.chunk_size)
        self._writer.start(profile="", library="robot-piper")
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._queue: queue.Queue = queue.Queue(self.config.queue_size)
        self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
        self._closed = False
        for topic, schema in TOPICS.items():
            self._channel(topic, schema)
        self._thread.start()

    # --- writer thread ---------------------------------------------------------------------------------------
    def _channel(self, topic: str, schema: str) -> int:
        if topic not in self._channels:
            if schema not in self._schema_ids:
                data = json.dumps(SCHEMAS[schema]).encode()
                self._schema_ids[schema] = self._writer.register_schema(schema, SchemaEncoding.JSONSchema, data)
            self._channels[topic] = self._writer.register_channel(topic, MessageEncoding.JSON, self._schema_ids[schema])
        return self._channels[topic]

    def _drain(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            kind, args = item
            if kind == "message":
                topic, schema, t_ns, payload = args
                channel = self._channel(topic, schema)
                self._writer.add_message(channel, t_ns, json.dumps(finite(payload)).encode(), t_ns)
                self.written[topic] = self.written.get(topic, 0) + 1
            elif kind == "metadata":
                self._writer.add_metadata(*args)
            elif kind == "attachment":
                name, media_type, data = args
                t_ns = time.time_ns()
                self._writer.add_attachment(t_ns, t_ns, name, media_type, data)

    def _put(self, kind: str, args: tuple) -> None:
        if self._closed:
            return
        try:
            self._queue.put_nowait((kind, args))
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        """Flush the queue, write the summary and close the file."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- producers -------------------------------------------------------------------------------------------
    def message(self, topic: str, schema: str, payload: dict, t_ns: int | None = None) -> None:
        self._put("message", (topic, schema, time.time_ns() if t_ns is None else t_ns, payload))

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._put("metadata", (name, {k: str(v) for k, v in data.items()}))

    def attachment(self, name: str, media_type: str, data: bytes) -> None:
        self._put("attachment", (name, media_type, data))

    def can_frame(self, msg: can.Message, direction: str) -> None:
        payload = {
            "t": float(msg.timestamp),
            "id": msg.arbitration_id,
            "dlc": msg.dlc,
            "data_hex": bytes(msg.data).hex(),
            "is_error": msg.is_error_frame,
        }
        self.message(f"/piper/can/{direction}", "piper.CanFrame", payload)

    def joint_state(self, s: Snapshot) -> None:
        if s.q_rad is None:
            return
        gripper = s.gripper.opening_m if s.gripper else None  # null, not NaN: JSON readers (Foxglove's) reject NaN
        payload = {
            "name": [*JOINT_NAMES, "gripper"],
            "position": [*map(float, s.q_rad), gripper],
            "velocity": [m.speed_rad_s if m else None for m in s.high_speed],
            "current": [m.current_a if m else None for m in s.high_speed],
            "enabled": list(s.enabled_joints),
            "feedback_age_s": float(s.feedback_age_s()),
        }
        self.message("/piper/joint_state", "piper.JointState", payload)
        if s.status is not None:
            st = s.status
            status = {
                "ctrl_mode": st.ctrl_mode,
                "arm_status": st.arm_status,
                "arm_status_name": st.status_name,
                "mode_feed": st.mode_feed,
                "motion_status": st.motion_status,
                "joint_limit_exceeded": list(st.joint_limit_exceeded),
                "joint_comm_error": list(st.joint_comm_error),
                "motors": [
                    {
                        "voltage_v": m.voltage_v,
                        "driver_temp_c": m.driver_temp_c,
                        "motor_temp_c": m.motor_temp_c,
                        "faults": list(m.faults),
                    }
                    if m
                    else dict.fromkeys(("voltage_v", "driver_temp_c", "motor_temp_c")) | {"faults": []}
                    for m in s.low_speed
                ],
                "gripper_faults": list(s.gripper.faults) if s.gripper else [],
            }
            self.message("/piper/status", "piper.Status", status)

    def command(self, cmd) -> None:
        payload = {
            "raw": [float(v) for v in cmd.raw_rad],
            "safe": [float(v) for v in cmd.safe_rad],
            "clamps": [c.__dict__ for c in cmd.clamps],
        }
        self.message("/piper/command", "piper.Command", payload)

    def ik(self, T_target: np.ndarray, result) -> None:
        payload = {
            "target": _pose(T_target),
            "q": [float(v) for v in result.q_rad],
            "reachable": bool(result.reachable),
            "position_error_m": float(result.position_error_m),
            "orientation_error_rad": float(result.orientation_error_rad),
            "iterations": int(result.iterations),
            "message": result.message,
        }
        self.message("/piper/ik", "piper.IK", payload)
        self.message(
            "/piper/target_pose",
            "foxglove.PoseInFrame",
            {"timestamp": _stamp(time.time_ns()), "frame_id": "base_link", "pose": _pose(T_target)},
        )

    def transforms(self, links: list[tuple[str, str, np.ndarray]], t_ns: int | None = None) -> None:
        t_ns = time.time_ns() if t_ns is None else t_ns
        transforms = []
        for parent, child, T in links:
            pose = _pose(T)
            transforms.append(
                {
                    "timestamp": _stamp(t_ns),
                    "parent_frame_id": parent,
                    "child_frame_id": child,
                    "translation": pose["position"],
                    "rotation": pose["orientation"],
                }
            )
        self.message("/tf", "foxglove.FrameTransforms", {"transforms": transforms}, t_ns)

    def image(self, camera: str, jpeg: bytes, t_ns: int) -> None:
        payload = {
            "timestamp": _stamp(t_ns),
            "frame_id": camera,
            "data": base64.b64encode(jpeg).decode("ascii"),
            "format": "jpeg",
        }
        self.message(f"/camera/{camera}/compressed", "foxglove.CompressedImage", payload, t_ns)

    def log(self, level: str, text: str, name: str = "robot_piper") -> None:
        t_ns = time.time_ns()
        payload = {
            "timestamp": _stamp(t_ns),
            "level": LOG_LEVELS.get(level, 0),
            "message": text,
            "name": name,
            "file": "",
            "line": 0,
        }
        self.message("/log", "foxglove.Log", payload, t_ns)
