"""Cameras (front, wrist) captured at a set rate with timestamps, behind a small interface tests can replace."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np


@dataclass(frozen=True)
class Frame:
    image_rgb: np.ndarray  # (H, W, 3) uint8
    t_ns: int  # host wall-clock time of capture (time.time_ns)


class Camera(Protocol):
    name: str
    height: int
    width: int

    def open(self) -> None: ...
    def read(self) -> Frame: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class CameraConfig:
    name: str = "front"
    source: str = "0"  # an OpenCV device index ("0") or a path/URL; "synthetic" for the generated test pattern
    width: int = 640
    height: int = 480
    fps: float = 30.0


class OpenCVCamera:
    def __init__(self, config: CameraConfig):
        self.config = config
        self.name, self.width, self.height = config.name, config.width, config.height
        self._cap: cv2.VideoCapture | None = None

    def open(self) -> None:
        source = int(self.config.source) if self.config.source.isdigit() else self.config.source
        self._cap = cv2.VideoCapture(source)
        if not self._cap.isOpened():
            raise ConnectionError(f"camera {self.name}: cannot open {self.config.source!r}")
        self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        self._cap.set(cv2.CAP_PROP_FPS, self.config.fps)

    def read(self) -> Frame:
        if self._cap is None:
            raise ConnectionError(f"camera {self.name} is not open")
        ok, bgr = self._cap.read()
        t_ns = time.time_ns()
        if not ok:
            raise ConnectionError(f"camera {self.name}: read failed")
        if bgr.shape[:2] != (self.height, self.width):
            bgr = cv2.resize(bgr, (self.width, self.height))
        return Frame(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), t_ns)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class SyntheticCamera:
    """A moving colour gradient with the frame number drawn in: for the simulated arm and tests."""

    def __init__(self, config: CameraConfig):
        self.config = config
        self.name, self.width, self.height = config.name, config.width, config.height
        self.count = 0

    def open(self) -> None:
        self.count = 0

    def read(self) -> Frame:
        x = np.linspace(0, 255, self.width, dtype=np.float32)[None, :]
        y = np.linspace(0, 255, self.height, dtype=np.float32)[:, None]
        shift = (self.count * 4) % 256
        img = np.stack([(x + shift) % 256 + 0 * y, (y + shift) % 256 + 0 * x, np.full_like(x + y, shift)], -1)
        img = np.ascontiguousarray(img.astype(np.uint8))
        cv2.putText(img, f"{self.name} {self.count}", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1)
        self.count += 1
        return Frame(img, time.time_ns())

    def close(self) -> None:
        pass


def make_camera(config: CameraConfig) -> Camera:
    return SyntheticCamera(config) if config.source == "synthetic" else OpenCVCamera(config)


class CameraRig:
    """One thread per camera reading at `rate_hz`; `latest()` never blocks; `on_frame(name, frame)` callbacks."""

    def __init__(self, cameras: list[Camera], rate_hz: float = 30.0):
        self.cameras = cameras
        self.rate_hz = rate_hz
        self.on_frame: list[Callable[[str, Frame], None]] = []
        self.errors: dict[str, str] = {}
        self._latest: dict[str, Frame] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self) -> CameraRig:
        for cam in self.cameras:
            cam.open()
            t = threading.Thread(target=self._run, args=(cam,), name=f"camera-{cam.name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def _run(self, cam: Camera) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                frame = cam.read()
            except ConnectionError as e:  # keep the last good frame; the error is reported, not raised
                self.errors[cam.name] = str(e)
            else:
                with self._lock:
                    self._latest[cam.name] = frame
                for callback in self.on_frame:
                    callback(cam.name, frame)
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def latest(self) -> dict[str, Frame]:
        with self._lock:
            return dict(self._latest)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        for cam in self.cameras:
            cam.close()

    def __enter__(self) -> CameraRig:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def encode_jpeg(image_rgb: np.ndarray, quality: int = 85) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()
