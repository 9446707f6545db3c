"""A camera's frame encoding (the cell's frame_encoding): the emulated camera publishes JPEG by
default and raw 8-bit grey where the cell says "raw" (as an industrial camera's mono8 stream: no
encoding or decoding cost, the host sees the rendered image exactly); anything else is refused."""
import dataclasses
import threading

import numpy as np
import pytest
import zenoh
from waiting import wait_for

from floorloop.cells import zenoh_keys
from floorloop.cells.checks import Invalid, check_cell
from floorloop.cells.description import load_cell
from floorloop.cells.zenoh_config import zenoh_config
from floorloop.protocol.camera_frames import Encoding, decode_frame
from floorloop.sim_bridge.cameras.publisher import EmulatedCameras
from floorloop.sim_bridge.robots.world import World


@pytest.mark.parametrize("encoding", ["jpeg", "raw"])
def test_the_camera_publishes_its_frames_in_the_cells_encoding(encoding):
    cell = load_cell()
    cell = dataclasses.replace(cell, cameras=tuple(dataclasses.replace(c, frame_encoding=encoding) for c in cell.cameras))
    world = World(cell, ports=None)
    session = zenoh.open(zenoh_config())
    frames, lock = [], threading.Lock()

    def on_frame(sample):
        with lock:
            frames.append(decode_frame(sample.payload.to_bytes()))

    subscriber = session.declare_subscriber(zenoh_keys.camera_frame("enc"), on_frame)
    try:
        cameras = EmulatedCameras(world, "enc", session)
        cameras.publish_due()
        wait_for(lambda: len(frames) == len(cell.cameras), timeout_s=10.0, what="a frame from every camera")
        for frame in frames:
            rendered = cameras.cameras[frame.camera].renderer.render(cameras.robot_views(), frame.timestamp_s)
            difference = np.abs(frame.image.astype(int) - rendered.astype(int))
            print(f"{encoding} {frame.camera}: |sent - rendered| mean {difference.mean():.2f}, max {difference.max()} grey levels")
            if encoding == "raw":
                assert frame.encoding == Encoding.RAW_GRAY8 and np.array_equal(frame.image, rendered)
            else:
                assert frame.encoding == Encoding.JPEG and 0 < difference.mean() < 3
    finally:
        subscriber.undeclare()
        session.close()
        world.close()


def test_an_unknown_frame_encoding_is_refused():
    cell = load_cell()
    bad = dataclasses.replace(cell, cameras=(dataclasses.replace(cell.cameras[0], frame_encoding="png"),))
    with pytest.raises(Invalid, match="frame_encoding"):
        check_cell(bad)
