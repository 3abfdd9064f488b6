import time

import cv2
import numpy as np
import pytest
from robot_piper.cameras import CameraConfig, CameraRig, Frame, OpenCVCamera, encode_jpeg, make_camera


class _CountingCamera:
    """A replacement camera, as a test or a new backend would provide."""

    def __init__(self, name):
        self.name, self.height, self.width = name, 8, 8
        self.reads = 0
        self.opened = self.closed = False

    def open(self):
        self.opened = True

    def read(self):
        self.reads += 1
        return Frame(np.full((8, 8, 3), self.reads % 256, np.uint8), time.time_ns())

    def close(self):
        self.closed = True


def test_rig_captures_at_the_set_rate_with_timestamps():
    cams = [_CountingCamera("front"), _CountingCamera("wrist")]
    seen = []
    rig = CameraRig(cams, rate_hz=50)
    rig.on_frame.append(lambda name, frame: seen.append((name, frame.t_ns)))
    with rig:
        time.sleep(0.5)
        latest = rig.latest()
    assert set(latest) == {"front", "wrist"}
    assert all(c.opened and c.closed for c in cams)
    for c in cams:
        assert 10 <= c.reads <= 40  # 50 Hz for 0.5 s = 25, loose for a loaded machine
    t_front = [t for name, t in seen if name == "front"]
    assert t_front == sorted(t_front)


def test_opencv_camera_reads_a_video_file(tmp_path):
    path = str(tmp_path / "clip.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(5):
        writer.write(np.full((48, 64, 3), (0, 0, 40 * i), np.uint8))  # BGR: red ramps up
    writer.release()
    cam = make_camera(CameraConfig("front", path, 32, 24))
    assert isinstance(cam, OpenCVCamera)
    cam.open()
    frames = [cam.read() for _ in range(5)]
    cam.close()
    assert frames[0].image_rgb.shape == (24, 32, 3)
    reds = [f.image_rgb[..., 0].mean() for f in frames]
    assert reds[-1] > reds[0] + 100  # RGB order: the red channel carries the ramp
    with pytest.raises(ConnectionError):
        OpenCVCamera(CameraConfig("x", str(tmp_path / "missing.avi"))).open()


def test_jpeg_round_trip():
    img = np.zeros((16, 16, 3), np.uint8)
    img[..., 2] = 200
    back = cv2.imdecode(np.frombuffer(encode_jpeg(img), np.uint8), cv2.IMREAD_COLOR)
    assert abs(int(back[..., 0].mean()) - 200) < 10  # BGR on decode: blue carries the RGB blue
