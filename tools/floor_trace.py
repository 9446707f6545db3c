"""Where the base and the people went during an emulated run, from the emulator's truth (its zenoh
state, read every period_s on a thread), and its picture: the MiR's map with its obstacles and the
stations, the base's path, the people's, and the closest the base came to each person during the trace
(outline to outline, the emulator's own measure every 20 ms of its clock, from the trace's start).

    with FloorTrace(sim) as trace:
        ...                                  # the workflow runs
    trace.plot(cell, out / "base_path.png", "name tags")
"""
from __future__ import annotations

import logging
import threading
from pathlib import Path

log = logging.getLogger(__name__)


class FloorTrace:
    def __init__(self, sim, period_s: float = 0.5):
        self.sim, self.period_s = sim, period_s
        self.base: list[tuple[float, float]] = []
        self.people: dict[str, list[tuple[float, float]]] = {}
        self.closest_m: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="floor-trace", daemon=True)

    def __enter__(self) -> FloorTrace:
        self.sim.measure_floor_afresh()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                truth = self.sim.truth()
            except RuntimeError as exc:  # the emulator is going (the end of a run) or slow to answer
                log.debug("floor trace: %s", exc)
                continue
            self.base.append((truth["mir"]["x_m"], truth["mir"]["y_m"]))
            for name, person in truth["floor"]["humans"].items():
                self.people.setdefault(name, []).append((person["x_m"], person["y_m"]))
            for pair, gap in truth["floor"]["closest_m"].items():
                if pair.startswith("mir|human/"):  # since the start, or since the person was placed
                    name = pair.split("/", 1)[1]
                    self.closest_m[name] = min(gap, self.closest_m.get(name, gap))

    def plot(self, cell, path: Path, title: str) -> None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.patches import Rectangle

        fig, ax = plt.subplots(figsize=(10, 6))
        ax.add_patch(Rectangle((0, 0), cell.mir.map.width_m, cell.mir.map.height_m, fill=False, color="black"))
        for o in cell.mir.map.obstacles:
            ax.add_patch(Rectangle((o.x_min_m, o.y_min_m), o.x_max_m - o.x_min_m, o.y_max_m - o.y_min_m,
                                   color="0.75"))
            ax.annotate(o.name, ((o.x_min_m + o.x_max_m) / 2, (o.y_min_m + o.y_max_m) / 2), ha="center", fontsize=7)
        for b in cell.station_bodies:
            ax.plot(b.x_m, b.y_m, "ks", markersize=4)
        if self.base:
            xs, ys = zip(*self.base)
            ax.plot(xs, ys, "-", color="tab:blue", linewidth=1.5, label="the base (truth)")
        for k, (name, points) in enumerate(self.people.items()):
            xs, ys = zip(*points)
            gap = self.closest_m.get(name)
            label = name + (f": closest {gap:.2f} m" if gap is not None else "")
            ax.plot(xs, ys, ".", color=f"C{k + 1}", markersize=3, label=label)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{title}: the base's path and the people (the emulator's truth)")
        ax.legend(fontsize=7, loc="upper left")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
