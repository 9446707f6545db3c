"""Camera sources behind one interface, the CameraSource protocol: latest() gives the newest frame of
each camera, close() stops.

- ZenohCameraSource: frames published on zenoh in protocol/camera_frames.py's format (emulated
  cameras, or a real camera's publisher); the timestamp is the publisher's (the emulator's: the
  middle of the exposure, in sim time).
- VideoCaptureSource: an OpenCV VideoCapture (a USB/UVC device index, or a stream URL such as
  rtsp://...), read on its own thread as fast as the device delivers; the timestamp is the host's
  clock when grab() returns (the frame has reached the host), minus a capture latency the caller
  states (mid-exposure to grab, measured once per camera model; 0 by default).
- ReplaySource: recorded frames (VideoFile, ImageFolder) played back on a thread at their own
  timestamps (scaled by speed, or as fast as possible), for replays; VideoFile's timestamps are the
  container's presentation times (or frame index / rate_hz), ImageFolder's come from a rate or
  from a number in each file name. Both can also be iterated directly, frame by frame.

Frames are grayscale (colour is converted on arrival). Only the newest frame per camera is kept, so
a slow consumer skips frames instead of falling behind.
"""
from __future__ import annotations

import heapq
import re
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from floorloop.protocol.camera_frames import CameraFrame, Encoding, FrameFormatError, decode_frame

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"}
_NUMBER = re.compile(r"\d+(?:\.\d+)?")


class CameraSourceError(RuntimeError):
    """A camera that cannot be opened, or a recording that cannot be replayed."""


@runtime_checkable
class CameraSource(Protocol):
    """What a consumer of camera frames (the fleet controller, the benches, the UI) may rely on, whatever
    the frames come from: zenoh, a live device, a recording."""

    frames_received: int  # frames taken in
    frames_rejected: int  # frames refused (undecodable, unreadable, empty)

    def latest(self) -> dict[str, CameraFrame]:
        """The newest frame of each camera seen so far, by camera name (a copy: safe to keep)."""
        ...

    def close(self) -> None:
        """Stops receiving (and releases a device or a subscription)."""
        ...


class _NewestFrames:
    """The newest frame per camera, shared between the thread that receives and the one that reads."""

    def __init__(self):
        self._lock = threading.Lock()
        self._latest: dict[str, CameraFrame] = {}
        self.frames_received = 0
        self.frames_rejected = 0

    def put(self, frame: CameraFrame) -> None:
        with self._lock:
            self.frames_received += 1
            current = self._latest.get(frame.camera)
            if current is None or frame.frame_id > current.frame_id:
                self._latest[frame.camera] = frame

    def reject(self) -> None:
        with self._lock:
            self.frames_rejected += 1

    def latest(self) -> dict[str, CameraFrame]:
        with self._lock:
            return dict(self._latest)


def grayscale(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image


class ZenohCameraSource(_NewestFrames):
    def __init__(self, session, key_expr: str):
        """key_expr: e.g. floorloop/<cell>/camera/*/frame (every camera of a cell)."""
        super().__init__()
        self._subscriber = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            frame = decode_frame(sample.payload.to_bytes())
        except FrameFormatError:
            self.reject()
            return
        self.put(frame)

    def close(self) -> None:
        self._subscriber.undeclare()


class VideoCaptureSource(_NewestFrames):
    """A live camera through OpenCV: device is a device index (USB/UVC) or a URL. settings are
    VideoCapture properties set before the first frame, e.g. {cv2.CAP_PROP_FRAME_WIDTH: 1280,
    cv2.CAP_PROP_FRAME_HEIGHT: 720, cv2.CAP_PROP_FPS: 30}; one the device refuses is an error. A UVC
    camera's exposure is one of them (cv2.CAP_PROP_AUTO_EXPOSURE, cv2.CAP_PROP_EXPOSURE), as is its
    gain. readout_s is the sensor's rolling-shutter readout, first row to last (the cell file's camera
    readout_s): the frames carry it, so each marker is stamped at its rows' time; capture_latency_s
    takes the grab time back to the middle row's exposure."""

    def __init__(self, camera: str, device: int | str, capture_latency_s: float = 0.0,
                 clock: Callable[[], float] = time.monotonic, api_preference: int = cv2.CAP_ANY,
                 settings: dict[int, float] | None = None, readout_s: float = 0.0):
        super().__init__()
        self.camera = camera
        self.readout_s = readout_s
        self._capture = cv2.VideoCapture(device, api_preference)
        if not self._capture.isOpened():
            raise CameraSourceError(f"{camera}: cannot open video capture {device!r}")
        for prop, value in (settings or {}).items():
            if not self._capture.set(prop, value):
                self._capture.release()
                raise CameraSourceError(f"{camera}: the capture refused property {prop} = {value}")
        self._latency_s = capture_latency_s
        self._clock = clock
        self._stop = threading.Event()
        self.ended = threading.Event()  # the device stopped delivering (unplugged, stream closed)
        self._thread = threading.Thread(target=self._run, name=f"capture-{camera}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        frame_id = 0
        try:
            while not self._stop.is_set():
                if not self._capture.grab():
                    return
                timestamp_s = self._clock() - self._latency_s
                ok, image = self._capture.retrieve()
                if not ok or image is None or image.size == 0:
                    self.reject()
                    continue
                self.put(CameraFrame(self.camera, frame_id, timestamp_s, grayscale(image), Encoding.RAW_GRAY8,
                                     self.readout_s))
                frame_id += 1
        finally:
            self.ended.set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._capture.release()


class VideoFile:
    """A recorded video's frames, in order, timestamped by the container (or index / rate_hz)."""

    def __init__(self, path: str | Path, camera: str, rate_hz: float | None = None):
        self.path, self.camera, self.rate_hz = Path(path), camera, rate_hz
        if rate_hz is not None and not rate_hz > 0:
            raise CameraSourceError(f"rate_hz must be positive, not {rate_hz}")
        if not self.path.is_file():
            raise CameraSourceError(f"{self.path}: no such video file")

    def __iter__(self) -> Iterator[CameraFrame]:
        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            raise CameraSourceError(f"{self.path}: not a video OpenCV can read")
        try:
            previous_s = -float("inf")
            frame_id = 0
            while capture.grab():
                if self.rate_hz is not None:
                    timestamp_s = frame_id / self.rate_hz
                else:
                    timestamp_s = capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                    if not timestamp_s > previous_s:
                        raise CameraSourceError(f"{self.path}: frame {frame_id} has no later timestamp than the one "
                                                "before it; give the frame rate")
                ok, image = capture.retrieve()
                if not ok:
                    raise CameraSourceError(f"{self.path}: frame {frame_id} cannot be decoded")
                yield CameraFrame(self.camera, frame_id, timestamp_s, grayscale(image), Encoding.RAW_GRAY8)
                previous_s = timestamp_s
                frame_id += 1
        finally:
            capture.release()


class ImageFolder:
    """A folder of images, one frame each, in file name order. Timestamps: frame index / rate_hz, or
    the last number in each file name times name_time_unit_s (e.g. 0.001 for frame_001234.png in ms);
    name-order timestamps must increase (zero-pad the numbers)."""

    def __init__(self, folder: str | Path, camera: str, rate_hz: float | None = None,
                 name_time_unit_s: float | None = None):
        self.folder, self.camera = Path(folder), camera
        if (rate_hz is None) == (name_time_unit_s is None):
            raise CameraSourceError("timestamps come from rate_hz or from the file names (name_time_unit_s): give one")
        if not self.folder.is_dir():
            raise CameraSourceError(f"{self.folder}: not a folder")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if not self.files:
            raise CameraSourceError(f"{self.folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        if rate_hz is not None:
            if not rate_hz > 0:
                raise CameraSourceError(f"rate_hz must be positive, not {rate_hz}")
            self.timestamps_s = [i / rate_hz for i in range(len(self.files))]
        else:
            self.timestamps_s = [self._time_in_name(p) * name_time_unit_s for p in self.files]
            for before, after, path in zip(self.timestamps_s, self.timestamps_s[1:], self.files[1:]):
                if not after > before:
                    raise CameraSourceError(f"{path.name}: its time is not after the previous file's (in name order)")
        self.unreadable: list[Path] = []

    @staticmethod
    def _time_in_name(path: Path) -> float:
        numbers = _NUMBER.findall(path.stem)
        if not numbers:
            raise CameraSourceError(f"{path.name}: no number in the file name to take its time from")
        return float(numbers[-1])

    def __iter__(self) -> Iterator[CameraFrame]:
        for frame_id, (path, timestamp_s) in enumerate(zip(self.files, self.timestamps_s)):
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None or image.dtype != np.uint8:
                self.unreadable.append(path)  # not an 8-bit image: skipped, as a camera's dropped frame
                continue
            yield CameraFrame(self.camera, frame_id, timestamp_s, grayscale(image), Encoding.RAW_GRAY8)


class ReplaySource(_NewestFrames):
    """Recorded frames of one or more cameras played back on a thread, merged in timestamp order: at
    speed times real time from the first frame's timestamp (speed None: as fast as they are read).
    `finished` is set after the last frame (or an error, kept in `error`)."""

    def __init__(self, *recordings: Iterable[CameraFrame], speed: float | None = 1.0):
        super().__init__()
        if speed is not None and not speed > 0:
            raise CameraSourceError(f"speed must be positive, not {speed}")
        self._recordings = recordings
        self._speed = speed
        self._stop = threading.Event()
        self.finished = threading.Event()
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name="replay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        start_wall = first_s = None
        try:
            for frame in heapq.merge(*self._recordings, key=lambda f: f.timestamp_s):
                if self._speed is not None:
                    if start_wall is None:
                        start_wall, first_s = time.monotonic(), frame.timestamp_s
                    due = start_wall + (frame.timestamp_s - first_s) / self._speed
                    if self._stop.wait(max(0.0, due - time.monotonic())):
                        return
                elif self._stop.is_set():
                    return
                self._count_unreadable()
                self.put(frame)
        except (CameraSourceError, cv2.error, OSError) as error:
            self.error = error
        finally:
            self._count_unreadable()
            self.finished.set()

    def _count_unreadable(self) -> None:
        """Files a recording skipped so far count as rejected frames (as a camera's dropped ones)."""
        with self._lock:
            self.frames_rejected = sum(len(getattr(r, "unreadable", ())) for r in self._recordings)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
