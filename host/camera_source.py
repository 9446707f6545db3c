"""Camera sources behind one interface: latest() gives the newest frame of each camera.

ZenohCameraSource takes frames published on zenoh in protocol/camera_frames.py's format (emulated
cameras, or a real camera's publisher). Frames arrive on zenoh's thread; only the newest per
camera is kept, so a slow consumer skips frames instead of falling behind.
"""
from __future__ import annotations

import threading

from floorloop.protocol.camera_frames import CameraFrame, FrameFormatError, decode_frame


class ZenohCameraSource:
    def __init__(self, session, key_expr: str):
        """key_expr: e.g. floorloop/<cell>/camera/*/frame (every camera of a cell)."""
        self._lock = threading.Lock()
        self._latest: dict[str, CameraFrame] = {}
        self.frames_received = 0
        self.frames_rejected = 0
        self._subscriber = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            frame = decode_frame(sample.payload.to_bytes())
        except FrameFormatError:
            with self._lock:
                self.frames_rejected += 1
            return
        with self._lock:
            self.frames_received += 1
            current = self._latest.get(frame.camera)
            if current is None or frame.frame_id > current.frame_id:
                self._latest[frame.camera] = frame

    def latest(self) -> dict[str, CameraFrame]:
        with self._lock:
            return dict(self._latest)

    def close(self) -> None:
        self._subscriber.undeclare()
