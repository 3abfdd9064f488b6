"""Camera frames for the simulated arm, rendered from its measured state (the simulated PiPER has no cameras).

A `robot_piper.cameras.Camera` that draws a small scene with OpenCV through a pinhole camera: a table (a 5 cm grid on
z = 0), a red block, and the arm itself as its URDF links at the measured joint angles (PlaCo FK), with the two
fingers spread by the measured gripper opening. `view="front"` looks at the arm from a fixed pose in front of it;
`view="wrist"` is mounted on the TCP and looks along the gripper's approach axis, so the table and block move through
the picture as the arm moves, as a wrist camera's would. Crude geometry, but every pixel follows the arm's state, so a
policy's observations, features and predicted futures change with what the arm does.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import cv2
import numpy as np
from robot_piper.cameras import Frame
from robot_piper.kinematics import PiperKinematics

LINKS = ("base_link", "link1", "link2", "link3", "link4", "link5", "link6", "tcp")
BLOCK_CENTER_M = np.array([0.30, 0.08, 0.02])
BLOCK_HALF_M = 0.02
FRONT_EYE_M, FRONT_TARGET_M = np.array([0.75, -0.3, 0.4]), np.array([0.15, 0.0, 0.2])

StateSource = Callable[[], tuple[np.ndarray | None, float]]  # () -> (q (6,) rad or None, gripper opening m)


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4x4 camera-to-world pose with +z along the view direction, +x right, +y down (OpenCV convention)."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def _block_edges() -> list[tuple[np.ndarray, np.ndarray]]:
    corners = [
        BLOCK_CENTER_M + BLOCK_HALF_M * np.array([sx, sy, sz]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)
    ]
    return [(a, b) for i, a in enumerate(corners) for b in corners[i + 1 :] if np.sum(np.abs(a - b) > 1e-9) == 1]


def _grid_lines(step_m: float = 0.05) -> list[tuple[np.ndarray, np.ndarray]]:
    ticks = np.arange(-0.4, 0.8 + 1e-9, step_m)
    lines = [(np.array([x, -0.5, 0.0]), np.array([x, 0.5, 0.0])) for x in ticks]
    return lines + [(np.array([-0.4, y, 0.0]), np.array([0.8, y, 0.0])) for y in np.arange(-0.5, 0.5 + 1e-9, step_m)]


class ArmViewCamera:
    """`view` "front" or "wrist"; frames of `height` x `width` drawn from `state()` at each `read()`."""

    def __init__(self, name: str, view: str, state: StateSource, width: int = 320, height: int = 240):
        if view not in ("front", "wrist"):
            raise ValueError(f"view must be 'front' or 'wrist', got {view!r}")
        self.name, self.view, self.state = name, view, state
        self.width, self.height = width, height
        self.focal_px = 0.9 * width if view == "front" else 0.6 * width
        self.kinematics: PiperKinematics | None = None  # one per camera: PlaCo models are not thread-safe
        self._grid, self._block = _grid_lines(), _block_edges()

    def open(self) -> None:
        self.kinematics = PiperKinematics()

    def close(self) -> None:
        self.kinematics = None

    def _project(self, T_world_cam: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world points -> (N, 2) pixels and (N,) visibility (in front of the camera)."""
        p = (points - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]
        visible = p[:, 2] > 0.02
        z = np.where(visible, p[:, 2], 1.0)
        uv = np.stack([self.focal_px * p[:, 0] / z + self.width / 2, self.focal_px * p[:, 1] / z + self.height / 2], 1)
        return uv, visible

    def _segments(self, img, T, segments, colour, thickness: int, samples: int = 12) -> None:
        """Segments as sampled polylines, projected in one go; the parts behind the camera drop out."""
        a = np.array([seg[0] for seg in segments])
        b = np.array([seg[1] for seg in segments])
        pts = a[:, None] + np.linspace(0.0, 1.0, samples)[None, :, None] * (b - a)[:, None]  # (S, samples, 3)
        uv, vis = self._project(T, pts.reshape(-1, 3))
        uv, vis = uv.reshape(len(segments), samples, 2), vis.reshape(len(segments), samples)
        vis &= np.all(np.abs(uv) < 1e4, axis=-1)
        pieces = []
        for line_uv, line_vis in zip(uv, vis, strict=True):
            if line_vis.all():
                pieces.append(line_uv)
                continue
            run: list[np.ndarray] = []
            for p, ok in zip(line_uv, line_vis, strict=True):
                if ok:
                    run.append(p)
                elif run:
                    pieces.append(np.array(run))
                    run = []
            if run:
                pieces.append(np.array(run))
        pieces = [np.round(p).astype(np.int32) for p in pieces if len(p) > 1]
        if pieces:
            cv2.polylines(img, pieces, False, colour, thickness, cv2.LINE_AA)

    def render(self, q_rad: np.ndarray, opening_m: float) -> np.ndarray:
        if self.kinematics is None:
            self.open()
        kin = self.kinematics
        points = np.array([kin.fk(q_rad, f)[:3, 3] for f in LINKS])
        T_tcp = kin.fk(q_rad, "tcp")
        img = np.empty((self.height, self.width, 3), np.uint8)
        img[:] = (205, 215, 225)  # the room
        if self.view == "front":
            T = _look_at(FRONT_EYE_M, FRONT_TARGET_M)
        else:
            T = T_tcp.copy()
            T[:3, 3] -= 0.06 * T_tcp[:3, 2]  # camera a little behind the fingertips, looking along the approach
        self._segments(img, T, self._grid, (150, 125, 100), 1)
        self._segments(img, T, self._block, (200, 30, 30), 2)
        if self.view == "front":
            colours = [(60, 60, 60), (230, 150, 20), (20, 150, 230), (30, 180, 60), (180, 60, 180), (60, 180, 180)]
            arm = [(points[i], points[i + 1]) for i in range(len(points) - 2)]
            for k, seg in enumerate(arm):
                self._segments(img, T, [seg], colours[k % len(colours)], 5, samples=2)
            uv, vis = self._project(T, points[:-1])
            for (u, v), ok in zip(uv, vis, strict=True):
                if ok:
                    cv2.circle(img, (int(u), int(v)), 4, (20, 20, 20), -1, cv2.LINE_AA)
        half = 0.5 * float(np.clip(opening_m, 0.0, 0.1))
        y_axis, z_axis = T_tcp[:3, 1], T_tcp[:3, 2]
        fingers = [(T_tcp[:3, 3] - 0.10 * z_axis, T_tcp[:3, 3] - 0.045 * z_axis)]  # the gripper body from link6
        for sign in (-1.0, 1.0):  # two fingers: from 4.5 cm behind the TCP to the TCP, offset by half the opening
            tip = T_tcp[:3, 3] + sign * half * y_axis
            fingers.append((tip - 0.045 * z_axis, tip))
        self._segments(img, T, fingers, (40, 40, 40), 4, samples=4)
        return img

    def read(self) -> Frame:
        q, opening = self.state()
        if q is None:
            raise ConnectionError(f"camera {self.name}: no joint state to render yet")
        return Frame(self.render(np.asarray(q, dtype=float), opening), time.time_ns())
