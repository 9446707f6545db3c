"""The worker behind every emulated sensor of the manipulator's side (cameras, ToF, laser scanners):
captures are taken on the sim clock's thread and rendered and published on a thread of their own, one
waiting capture per sensor. While a sensor's capture waits, its next ones are dropped (their ids
still count), as a real device on a busy bus drops frames; a capture nobody subscribes to is not
rendered at all (a 1080p frame costs tens of ms of a core).
"""
from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable, Iterable
from typing import Any

log = logging.getLogger(__name__)


class CaptureWorker:
    def __init__(self, name: str, sensors: Iterable[str], render: Callable[[Any], bytes]):
        """render(capture) gives the message to publish for a capture taken by offer()."""
        self.name, self.render = name, render
        self.sent = dict.fromkeys(sensors, 0)  # messages published, per sensor
        self._publishers: dict[str, object] = {}
        self._work: queue.Queue[tuple[str, Any] | None] = queue.Queue()
        self._pending: set[str] = set()
        self._thread: threading.Thread | None = None

    def start(self, publishers: dict[str, object]) -> None:
        """Publishes each sensor's messages on publishers[sensor] (zenoh publishers; none: nothing is rendered)."""
        self._publishers = dict(publishers)
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is not None:
            self._work.put(None)
            self._thread.join(timeout=5.0)
            self._thread = None

    def wanted(self, sensor: str) -> bool:
        """Whether a capture of sensor now would be rendered: someone subscribes and none is waiting."""
        publisher = self._publishers.get(sensor)
        return publisher is not None and publisher.matching_status.matching and sensor not in self._pending

    def offer(self, sensor: str, take: Callable[[], Any]) -> None:
        """Takes a capture (take(), on the caller's thread: the pose and time of now) if it is wanted."""
        if self.wanted(sensor):
            capture = take()  # first: a capture that raises must not leave the sensor waiting for ever
            self._pending.add(sensor)
            self._work.put((sensor, capture))

    def _run(self) -> None:
        while (item := self._work.get()) is not None:
            sensor, capture = item
            try:
                self._publishers[sensor].put(self.render(capture))
                self.sent[sensor] += 1
            except Exception:  # a bad capture must not end the sensor
                log.exception("%s: a capture of %s failed", self.name, sensor)
            finally:
                self._pending.discard(sensor)
