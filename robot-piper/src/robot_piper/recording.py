"""Wire a running ArmSession (and cameras) into an McapRecorder: raw CAN, state, commands, TF, images, log lines."""

from __future__ import annotations

import hashlib
import json
import threading
import time

from .cameras import CameraRig, Frame, encode_jpeg
from .kinematics import PiperKinematics
from .recorder import McapRecorder
from .session import ArmSession


class SessionRecording:
    """Start after the session is open; `stop()` detaches every hook and stops the sampler (the recorder stays open)."""

    def __init__(
        self,
        session: ArmSession,
        recorder: McapRecorder,
        kinematics: PiperKinematics | None = None,
        cameras: CameraRig | None = None,
        state_hz: float = 50.0,
    ):
        self.session, self.recorder, self.kinematics, self.cameras = session, recorder, kinematics, cameras
        self.state_hz = state_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, name="mcap-sampler", daemon=True)
        self._hooks = [
            (session.driver.rx_hooks, lambda msg: recorder.can_frame(msg, "rx")),
            (session.driver.tx_hooks, lambda msg: recorder.can_frame(msg, "tx")),
            (session.arm.event_hooks, recorder.log),
            (session.arm.command_hooks, recorder.command),
            (session.arm.ik_hooks, recorder.ik),
        ]
        if cameras is not None:
            self._hooks.append((cameras.on_frame, self._on_frame))

    def _on_frame(self, name: str, frame: Frame) -> None:
        self.recorder.image(name, encode_jpeg(frame.image_rgb), frame.t_ns)

    def write_metadata(self) -> None:
        s, cfg = self.session, self.session.config
        limits = {
            f"joint{m}": {"min_rad": r.min_angle_rad, "max_rad": r.max_angle_rad, "max_speed_rad_s": r.max_speed_rad_s}
            for m, r in sorted(s.limit_replies.items())
        }
        urdf = self.kinematics.urdf_path.read_bytes() if self.kinematics else b""
        self.recorder.metadata(
            "piper",
            {
                "robot": cfg.robot,
                "firmware": s.firmware or "unknown",
                "can_interface": s.driver.bus.channel_info,
                "bitrate": cfg.bus.bitrate,
                "firmware_limits": json.dumps(limits),
                "safety_limits_lower_rad": json.dumps(list(s.arm.filter.limits.lower_rad)),
                "safety_limits_upper_rad": json.dumps(list(s.arm.filter.limits.upper_rad)),
                "urdf_sha256": hashlib.sha256(urdf).hexdigest(),
                "driver": "robot-piper 0.1.0",
            },
        )
        if urdf:  # as a file, and on the topic that Foxglove's 3D panel reads
            self.recorder.attachment("piper.urdf", "application/xml", urdf)
            self.recorder.message("/robot_description", "std_msgs/String", {"data": urdf.decode()})

    def start(self) -> SessionRecording:
        self.write_metadata()
        for hooks, fn in self._hooks:
            hooks.append(fn)
        self._thread.start()
        return self

    def _sample(self) -> None:
        period = 1.0 / self.state_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            snap = self.session.driver.snapshot()
            self.recorder.joint_state(snap)
            if self.kinematics is not None and snap.q_rad is not None:
                self.recorder.transforms(self.kinematics.link_transforms(snap.q_rad))
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        for hooks, fn in self._hooks:
            if fn in hooks:
                hooks.remove(fn)

    def __enter__(self) -> SessionRecording:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
