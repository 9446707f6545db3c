"""Camera sources on real recordings written here: a video file (cv2.VideoWriter, MJPG in AVI), read
by VideoFile and by VideoCaptureSource (OpenCV's capture, as for a device or a URL), and image
folders (cv2.imwrite) with timestamps from a rate or from the file names; replays of several
cameras merged in time; zenoh frames among garbage; bad input (unreadable images, missing files,
undatable names)."""
import time

import cv2
import numpy as np
import pytest
import zenoh

from floorloop.cells import zenoh_keys
from floorloop.cells.zenoh_config import zenoh_config
from floorloop.host.vision.camera_sources import (
    CameraSource,
    CameraSourceError,
    ImageFolder,
    ReplaySource,
    VideoCaptureSource,
    VideoFile,
    ZenohCameraSource,
)
from floorloop.protocol.camera_frames import CameraFrame, encode_frame

WIDTH, HEIGHT, FRAMES, RATE_HZ = 160, 120, 8, 20.0
WAIT_S = 30.0  # generous: the machine is shared


def pattern(index: int) -> np.ndarray:
    """A frame that says which it is: a bright bar whose position is the index, on a gradient."""
    image = np.tile(np.linspace(40, 120, WIDTH, dtype=np.uint8), (HEIGHT, 1))
    image[:, 10 + index * 15:20 + index * 15] = 230
    return image


def frame_index(image: np.ndarray) -> int:
    """Which pattern an image is (the bar's position), robust to JPEG loss."""
    return int(np.argmin([np.abs(image.astype(int) - pattern(i)).mean() for i in range(FRAMES)]))


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "cam0.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), RATE_HZ, (WIDTH, HEIGHT))
    assert writer.isOpened()
    for i in range(FRAMES):
        writer.write(cv2.cvtColor(pattern(i), cv2.COLOR_GRAY2BGR))  # colour, as most cameras record
    writer.release()
    return path


def write_folder(folder, names, colour=False):
    folder.mkdir()
    for i, name in enumerate(names):
        image = pattern(i)
        assert cv2.imwrite(str(folder / name), cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if colour else image)
    return folder


def test_video_file_frames_in_order_with_the_container_timestamps(video):
    frames = list(VideoFile(video, "cam0"))
    assert [f.frame_id for f in frames] == list(range(FRAMES))
    assert [frame_index(f.image) for f in frames] == list(range(FRAMES))
    assert all(f.image.shape == (HEIGHT, WIDTH) and f.image.dtype == np.uint8 for f in frames)
    timestamps = [f.timestamp_s for f in frames]
    print(f"\nvideo timestamps (container): {[round(t, 3) for t in timestamps]}")
    assert timestamps == pytest.approx([i / RATE_HZ for i in range(FRAMES)], abs=1e-3)
    # Given a rate, the timestamps are index / rate instead.
    assert [f.timestamp_s for f in VideoFile(video, "cam0", rate_hz=10.0)] == [i / 10.0 for i in range(FRAMES)]


def test_replay_of_a_video_delivers_the_last_frame_and_finishes(video):
    source = ReplaySource(VideoFile(video, "cam0"), speed=20.0)
    try:
        assert source.finished.wait(WAIT_S)
        assert source.error is None
        latest = source.latest()["cam0"]
        assert latest.frame_id == FRAMES - 1 and frame_index(latest.image) == FRAMES - 1
        assert source.frames_received == FRAMES
    finally:
        source.close()


def test_video_capture_stamps_each_frame_when_it_is_grabbed(video):
    """The same capture path as a USB device or a URL, on a file (the only device a test machine has)."""
    before = time.monotonic()
    source = VideoCaptureSource("cam0", str(video), capture_latency_s=0.01)
    try:
        assert source.ended.wait(WAIT_S)
        after = time.monotonic()
        latest = source.latest()["cam0"]
        assert latest.frame_id == FRAMES - 1 and frame_index(latest.image) == FRAMES - 1
        assert before - 0.01 <= latest.timestamp_s <= after - 0.01
        assert source.frames_received == FRAMES
    finally:
        source.close()


def test_video_capture_applies_its_settings(video):
    source = VideoCaptureSource("cam0", str(video), settings={cv2.CAP_PROP_POS_FRAMES: 5})  # the file honours a seek
    try:
        assert source.ended.wait(WAIT_S)
        assert source.frames_received == FRAMES - 5 and frame_index(source.latest()["cam0"].image) == FRAMES - 1
    finally:
        source.close()
    with pytest.raises(CameraSourceError, match="refused property"):  # a file has no exposure to set
        VideoCaptureSource("cam0", str(video), settings={cv2.CAP_PROP_EXPOSURE: 0.01})


def test_video_capture_that_cannot_open_says_so(tmp_path):
    with pytest.raises(CameraSourceError, match="cannot open"):
        VideoCaptureSource("cam0", str(tmp_path / "missing.avi"))


def test_a_file_that_is_not_a_video(tmp_path):
    path = tmp_path / "notes.avi"
    path.write_bytes(b"not a video at all" * 100)
    with pytest.raises(CameraSourceError, match="not a video"):
        list(VideoFile(path, "cam0"))
    with pytest.raises(CameraSourceError, match="no such video"):
        VideoFile(tmp_path / "missing.avi", "cam0")
    source = ReplaySource(VideoFile(path, "cam0"), speed=None)  # the replay thread reports, it does not die silently
    assert source.finished.wait(WAIT_S)
    assert isinstance(source.error, CameraSourceError) and source.latest() == {}
    source.close()


def test_image_folder_in_name_order_timestamped_by_rate(tmp_path):
    folder = write_folder(tmp_path / "cam0", [f"img_{i:03d}.png" for i in range(FRAMES)], colour=True)
    frames = list(ImageFolder(folder, "cam0", rate_hz=RATE_HZ))
    assert [frame_index(f.image) for f in frames] == list(range(FRAMES))
    assert all(f.image.ndim == 2 for f in frames)  # colour converted to grayscale
    assert [f.timestamp_s for f in frames] == [i / RATE_HZ for i in range(FRAMES)]


def test_image_folder_timestamped_by_file_names_skips_unreadable_images(tmp_path):
    names = [f"cam0_{1000 + 40 * i:06d}.png" for i in range(FRAMES)]
    folder = write_folder(tmp_path / "cam0", names)
    (folder / names[3]).write_bytes(b"\x89PNG\r\n\x1a\n truncated")  # a corrupt image among good ones
    (folder / "notes.txt").write_text("not an image, not a frame")
    recording = ImageFolder(folder, "cam0", name_time_unit_s=0.001)
    frames = list(recording)
    assert [f.frame_id for f in frames] == [i for i in range(FRAMES) if i != 3]
    assert [f.timestamp_s for f in frames] == pytest.approx([1.0 + 0.04 * i for i in range(FRAMES) if i != 3])
    assert recording.unreadable == [folder / names[3]]
    source = ReplaySource(ImageFolder(folder, "cam0", name_time_unit_s=0.001), speed=None)
    assert source.finished.wait(WAIT_S)
    assert source.frames_received == FRAMES - 1 and source.frames_rejected == 1
    source.close()


def test_image_folder_bad_timestamps_and_folders(tmp_path):
    unpadded = write_folder(tmp_path / "unpadded", ["t_9.png", "t_10.png"])  # name order 10 before 9
    with pytest.raises(CameraSourceError, match="not after"):
        ImageFolder(unpadded, "cam0", name_time_unit_s=1.0)
    undated = write_folder(tmp_path / "undated", ["first.png", "second.png"])
    with pytest.raises(CameraSourceError, match="no number"):
        ImageFolder(undated, "cam0", name_time_unit_s=1.0)
    with pytest.raises(CameraSourceError, match="give one"):
        ImageFolder(undated, "cam0")
    with pytest.raises(CameraSourceError, match="give one"):
        ImageFolder(undated, "cam0", rate_hz=10.0, name_time_unit_s=1.0)
    with pytest.raises(CameraSourceError, match="not a folder"):
        ImageFolder(tmp_path / "missing", "cam0", rate_hz=10.0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(CameraSourceError, match="no images"):
        ImageFolder(tmp_path / "empty", "cam0", rate_hz=10.0)


def test_replay_merges_cameras_in_time_order(tmp_path):
    """Two cameras recorded side by side, replayed together: each camera's newest frame is its last,
    and frames were delivered in timestamp order across cameras."""
    cam0 = write_folder(tmp_path / "cam0", [f"{10 * i:04d}.png" for i in range(FRAMES)])
    cam1 = write_folder(tmp_path / "cam1", [f"{10 * i + 5:04d}.png" for i in range(FRAMES)])
    delivered = []

    class Recording(ReplaySource):
        def put(self, frame):
            delivered.append((frame.timestamp_s, frame.camera))
            super().put(frame)

    source = Recording(ImageFolder(cam0, "cam0", name_time_unit_s=0.001),
                       ImageFolder(cam1, "cam1", name_time_unit_s=0.001), speed=50.0)
    try:
        assert source.finished.wait(WAIT_S)
        latest = source.latest()
        assert latest["cam0"].frame_id == FRAMES - 1 and latest["cam1"].frame_id == FRAMES - 1
        assert delivered == sorted(delivered) and len(delivered) == 2 * FRAMES
        assert [c for _, c in delivered[:4]] == ["cam0", "cam1", "cam0", "cam1"]
    finally:
        source.close()


def zenoh_session(listen: str | None = None, connect: str | None = None):
    return zenoh.open(zenoh_config([listen] if listen else [], [connect] if connect else []))


def test_zenoh_source_survives_garbage_and_keeps_the_newest_frame(free_tcp_port):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    with zenoh_session(listen=endpoint) as camera_side, zenoh_session(connect=endpoint) as host_side:
        source = ZenohCameraSource(host_side, zenoh_keys.camera_frame("test"))
        publisher = camera_side.declare_publisher(zenoh_keys.camera_frame("test", "cam0"))
        good = [encode_frame(CameraFrame("cam0", i, i / RATE_HZ, pattern(i))) for i in range(3)]
        bad = [b"", b"FLCF", good[0][:-5], good[1][:30] + b"\xff" * (len(good[1]) - 30)]
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline and source.frames_received < 4:  # two whole batches at least
            for payload in bad + [good[2], good[0]]:  # newest first: an older frame must not replace it
                publisher.put(payload)
            time.sleep(0.05)
        latest = source.latest()["cam0"]
        assert latest.frame_id == 2 and frame_index(latest.image) == 2
        assert source.frames_rejected >= len(bad)
        source.close()


def test_every_source_is_a_camera_source(video, tmp_path, free_tcp_port):
    """The declared CameraSource protocol is what each kind of source is, so a consumer typed on it takes
    any of them; something without close() or the counters is not one."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    with zenoh_session(listen=endpoint) as session:
        sources = [ZenohCameraSource(session, zenoh_keys.camera_frame("test")), VideoCaptureSource("cam0", str(video)),
                   ReplaySource(ImageFolder(write_folder(tmp_path / "f", ["0.png", "1.png"]), "cam0", rate_hz=RATE_HZ),
                                speed=None)]
        try:
            for source in sources:
                assert isinstance(source, CameraSource), type(source).__name__
                assert isinstance(source.latest(), dict)
        finally:
            for source in sources:
                source.close()

    class NewestOnly:
        frames_received = frames_rejected = 0

        def latest(self) -> dict:
            return {}

    assert not isinstance(NewestOnly(), CameraSource)
