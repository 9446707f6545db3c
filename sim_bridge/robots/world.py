"""The emulated cell's world: the ground truth. Each robot is its physics, the real firmware (SITL,
stepped with the physics) and its UDP link; the world steps them at the physics rate, resolves
collisions with walls, obstacles and each other, applies faults and keeps the event log."""
from __future__ import annotations

import heapq
import math
import random
import selectors
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from floorloop.cells.description import CellDescription, RobotSpec
from floorloop.protocol.can_segments import Reassembler, can_id, segment
from floorloop.protocol.errors import ProtocolError
from floorloop.protocol.espota import ota_password
from floorloop.sim_bridge.emulated_secrets import sim_robot_key
from floorloop.sim_bridge.fieldbus.ptys import Pty, SlcanAdapter
from floorloop.sim_bridge.robots.firmware import FirmwareBatch, SitlFirmware
from floorloop.sim_bridge.robots.links import Peer, RobotLink
from floorloop.sim_bridge.robots.ota_server import OtaEndpoints, OtaServer
from floorloop.sim_bridge.robots.physics import Fleet, RobotBody
from floorloop.sim_bridge.robots.robot_flash import RobotFlash

CONTACT_RELEASE_M = 0.005
CAN_PEER: Peer = ("0.0.0.0", 0)  # where the firmware's answers to CAN requests go
SERIAL_POLL_STEPS = 10  # consoles and the CAN adapter are read every 10 ms of sim time
REMOTE_EXTRAPOLATION_S = 0.2  # other shards' robots move on by their last twist for at most this long


@dataclass
class Event:
    t_s: float
    kind: str  # collision, fault, reboot
    robot_id: int | None
    detail: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"t_s": self.t_s, "kind": self.kind, "robot_id": self.robot_id, **self.detail}


class SimRobot:
    """One robot: its row of the world's fleet (physics), its firmware and its link. The world steps
    them all at once (World.step)."""

    def __init__(self, spec: RobotSpec, key: bytes, rng: random.Random, udp_address: Peer | None, fleet: Fleet,
                 index: int):
        self.spec = spec
        self.key = key
        self.fleet, self.index = fleet, index
        self.body = RobotBody(fleet, index)
        self.link = RobotLink(udp_address, rng)
        self.console: Pty | None = None
        self.firmware: SitlFirmware | None = None
        self.flash: RobotFlash | None = None  # in World's flash_dir
        self.ota: OtaServer | None = None
        self.reset(rng)

    def reset(self, rng: random.Random) -> None:
        """Back to the cell's start: pose, battery, a freshly provisioned firmware, a clean link."""
        self.rng = rng  # its slip noise and its link's faults draw from it
        self.fleet.reset(self.index)
        self.link.reset(rng)
        if self.firmware is not None:
            self.firmware.close()
        self.firmware = SitlFirmware()
        self.bricked = False  # a fault: the next image flashed does not boot
        self._provision(self.key)
        self.in_contact_with: set[str] = set()
        self.can_reassembler = Reassembler()
        self.can_replies: list[bytes] = []
        self.can_transfer_id = 0

    def _provision(self, key: bytes) -> None:
        """As a person would over the serial console, before the first boot."""
        self.firmware.boot()
        for line in (f"set robot_id {self.spec.id}", f"set key {key.hex()}",
                     f"set wheel_radius_m {self.spec.wheel_radius_m}", f"set wheelbase_m {self.spec.wheelbase_m}",
                     f"set encoder_counts_per_rev {self.spec.encoder_counts_per_rev}", "save"):
            self.firmware.console(line.encode() + b"\n")
        replies = self.firmware.console_lines()
        if replies.count("ok") != 6:
            raise RuntimeError(f"robot {self.spec.id}: provisioning failed: {replies}")
        self.firmware.boot()

    @property
    def duty(self) -> tuple[float, float]:
        """The firmware's motor duties (left, right) of the last step."""
        return float(self.fleet.duty[0, self.index]), float(self.fleet.duty[1, self.index])

    def send_packets(self, now_s: float) -> None:
        """What the firmware sent goes out on its link, or to the CAN bus."""
        for data, peer in self.firmware.sent_packets():
            if peer == CAN_PEER:
                self.can_replies.append(data)
            else:
                self.link.send(data, peer, now_s)

    # ------------------------------------------------------------- flash, bootloader, OTA

    def enter_bootloader(self) -> None:
        """Reset with GPIO0 low: the firmware's config goes to the flash's config sector, the link goes
        quiet, the console's pty is the ROM loader's until it runs the application."""
        if self.console is None:
            raise ValueError(f"robot {self.spec.id} has no console pty (the world serves none)")
        self.flash.store_config(self.firmware.storage())
        self.link.faults.cut_until_s = math.inf
        self.flash.bootloader.enter(self.console)

    def boot_from_flash(self) -> None:
        """Power on from what the flash holds: the config sector's blob (none when erased) and the version
        the application image carries (the version stays when the image carries no record)."""
        self.firmware.load_storage(self.flash.stored_config())
        version = self.flash.image_version()
        if version is not None:
            self.firmware.set_version(version)
        self.link.faults.cut_until_s = math.inf if self.bricked else -math.inf
        self.firmware.boot()

    def serve_updates(self) -> None:
        """An image the OTA endpoint took is written to flash and booted (the Arduino core reboots after
        an update); a bootloader that has run the application boots it."""
        if self.ota is not None and self.ota.staged is not None:
            image, self.ota.staged = self.ota.staged, None
            self.flash.write_image(image)
            self.flash.store_config(self.firmware.storage())
            self.boot_from_flash()
        if self.flash is not None and self.flash.in_bootloader and not self.flash.bootloader.active:
            self.flash.bootloader.pty = None
            self.boot_from_flash()

    def ota_silent(self, moving: bool = True) -> bool:
        """No OTA: it runs no application, or (moving) its wheels turn (OtaServer: no update runs then)."""
        off = self.link.faults.cut_until_s == math.inf  # in its loader, or a flashed image that did not boot
        return off or moving and (any(abs(w) > 1e-3 for w in self.body.wheel_speeds_rad_s) or any(self.duty))

    def serve_console(self) -> None:
        """Bytes typed on the console's pty go to the firmware; its lines come back (in bootloader mode
        the ROM loader serves the pty)."""
        if self.flash is not None and self.flash.in_bootloader:
            return
        typed = self.console.read()
        if typed and self.firmware.console(typed):
            self.firmware.boot()  # the console's reboot command
        for line in self.firmware.console_lines():
            self.console.write(line.encode() + b"\r\n")

    def close(self) -> None:
        if self.flash is not None:
            self.flash.close()
        self.link.close()
        if self.console is not None:
            self.console.close()
        self.firmware.close()


class World:
    """ports: "cell" binds each robot's UDP endpoint from the cell, "any" binds free loopback ports
    (tests), None binds nothing (lockstep scripts inject datagrams with inject_packet)."""

    def __init__(self, cell: CellDescription, seed: int | None = None, ports: str | None = "cell", serial: bool = False,
                 robot_ids: list[int] | None = None, flash_dir: str | None = None):
        """serial: also serve each robot's console and the cell's CAN bus (slcan) on pseudo-terminals.
        robot_ids: run only these of the cell's robots (one shard of it; each draws the random stream
        it has in the whole cell); the others are other shards' (set_remote_robots).
        flash_dir: where each robot's flash chip is a file (robot-<id>.flash); a scratch folder by default.
        With ports, each robot serves OTA updates (ArduinoOTA) at its cell's `ota` address."""
        self.cell = cell
        specs = list(cell.robots) if robot_ids is None else [cell.robot(i) for i in robot_ids]
        self.seed = cell.sim.seed if seed is None else seed
        self.dt_s = 1.0 / cell.sim.physics_rate_hz
        self.time_s = 0.0
        self.steps = 0
        self.events: list[Event] = []
        rngs = self._robot_rngs()
        self.fleet = Fleet(specs, cell.arena, cell.obstacles, CONTACT_RELEASE_M)
        self.robots = {spec.id: SimRobot(spec, sim_robot_key(cell, spec.id), rngs[spec.id],
                                         self._udp_address(spec, ports), self.fleet, index)
                       for index, spec in enumerate(specs)}
        self._order = list(self.robots.values())  # fleet index -> robot
        self._firmware = FirmwareBatch(self.fleet.encoder_count, self.fleet.battery_v, self.fleet.duty,
                                       self.fleet.brake)
        self._sockets: selectors.BaseSelector | None = None
        if ports is not None:
            self._sockets = selectors.DefaultSelector()
            for robot in self._order:
                self._sockets.register(robot.link.sock, selectors.EVENT_READ, robot.link)
        self._in_contact: set[int] = set()  # fleet indices of robots still touching something
        # Other shards' robots: their shard_poses() rows, (x, y, radius) as heard, velocities, when heard.
        self._remote: list[list[float]] = []
        self._remote_ids: list[int] = []
        self._remote_at = np.zeros((0, 3))
        self._remote_velocity = np.zeros((0, 3))
        self._remote_heard_s = 0.0
        self._bind()
        self._scheduled: list[tuple[float, int, dict]] = []  # (at_s, order, fault), still to come
        self._script: list[tuple[float, int, dict]] = []  # everything scheduled, for reset()
        self._schedule_order = 0
        self.collisions = 0
        self.can_adapter = SlcanAdapter() if serial else None
        if serial:
            for robot in self.robots.values():
                robot.console = Pty()
        self._scratch = tempfile.TemporaryDirectory(prefix="floorloop-flash-") if flash_dir is None else None
        self._ota = OtaEndpoints() if ports is not None else None
        for robot in self.robots.values():
            robot.flash = RobotFlash(f"{flash_dir or self._scratch.name}/robot-{robot.spec.id}.flash", robot.key)
            if self._ota is not None:
                address = robot.spec.ota_address if ports == "cell" else ("127.0.0.1", 0)
                robot.ota = self._ota.add(address, ota_password(robot.key), robot.ota_silent)
        self.host_replies: list[tuple[int, bytes, Peer]] = []  # what robots sent, for scripted hosts
        self.fault_handlers: dict[str, Callable[[dict], None]] = {}  # kind prefix -> device's handler

    def _bind(self) -> None:
        """The per-step lists of every robot's firmware, link channels and random draws (again after
        a reset replaced them)."""
        self._firmware.set_robots([robot.firmware for robot in self._order])
        self._inbound = [robot.link.to_robot for robot in self._order]
        self._outbound = [robot.link.to_host for robot in self._order]
        self._link_faults = [robot.link.faults for robot in self._order]
        self._draws = [robot.rng.random for robot in self._order for _ in range(2)]  # Fleet.step's uniforms
        self._uniforms = self.fleet.uniforms.reshape(-1)

    def _robot_rngs(self) -> dict[int, random.Random]:
        rng = random.Random(self.seed)
        return {spec.id: random.Random(rng.getrandbits(64)) for spec in self.cell.robots}

    def reset(self) -> None:
        """Back to time 0 with the same seed: the same run can be repeated; endpoints stay."""
        self.time_s, self.steps = 0.0, 0
        self.events.clear()
        self._scheduled = list(self._script)
        heapq.heapify(self._scheduled)
        self.host_replies.clear()
        self.collisions = 0
        self._in_contact.clear()
        rngs = self._robot_rngs()
        for rid, robot in self.robots.items():
            robot.reset(rngs[rid])
        self._bind()

    def _serve_serial(self) -> None:
        for robot in self.robots.values():
            robot.serve_console()
        by_id = {can_id(rid, to_robot=True): robot for rid, robot in self.robots.items()}
        for identifier, data in self.can_adapter.poll():
            robot = by_id.get(identifier)  # extended-id frames never match: SPEC.md 9 uses 11-bit ids
            if robot is None:
                continue  # another node's traffic on the bus
            try:
                frame = robot.can_reassembler.push(data)
            except ProtocolError:
                continue  # a broken transfer: the next START begins afresh
            if frame is not None:
                robot.firmware.receive(frame, CAN_PEER)
        for rid, robot in self.robots.items():
            for frame in robot.can_replies:
                for chunk in segment(frame, robot.can_transfer_id):
                    self.can_adapter.send(can_id(rid, to_robot=False), chunk)
                robot.can_transfer_id = (robot.can_transfer_id + 1) & 0x1F
            robot.can_replies.clear()

    @staticmethod
    def _udp_address(spec: RobotSpec, ports: str | None) -> Peer | None:
        if ports is None:
            return None
        return spec.udp_address if ports == "cell" else ("127.0.0.1", 0)

    # ---------------------------------------------------------------------------------- stepping

    def step(self, count: int = 1) -> None:
        """count physics steps. Each: due faults; datagrams due reach the firmware; every robot's
        firmware steps on its encoders and battery (one native call), its packets go out on its link;
        every robot's physics steps (one native call), in robot order each moving or colliding;
        datagrams due leave for their hosts."""
        fleet, firmware, robots = self.fleet, self._firmware, self._order
        for _ in range(count):
            now = self.time_s
            while self._scheduled and self._scheduled[0][0] <= now:
                self.inject_fault(heapq.heappop(self._scheduled)[2])
            if self._sockets is not None:
                for key, _ in self._sockets.select(0):
                    key.data.poll(now)
            for i, channel in enumerate(self._inbound):
                if channel.next_s <= now:
                    for data, peer in channel.due(now):
                        robots[i].firmware.receive(data, peer)
            fleet.sense()
            firmware.link_up[:] = [now >= faults.cut_until_s for faults in self._link_faults]
            if firmware.step(now):
                for i in np.flatnonzero(firmware.packets_queued).tolist():
                    robots[i].send_packets(now)
            self._uniforms[:] = [draw() for draw in self._draws]
            if self._remote_ids:
                self._move_remote_robots(now)
            touching = np.flatnonzero(fleet.touching_count).tolist() if fleet.step(now, self.dt_s) else []
            if touching or self._in_contact:
                self._log_contacts(sorted(self._in_contact.union(touching)))
            for i, channel in enumerate(self._outbound):
                if channel.next_s <= now:
                    robot = robots[i]
                    sent = robot.link.flush(now)
                    if robot.link.sock is None:  # scripted hosts read them here; with sockets, hosts do
                        self.host_replies += [(robot.spec.id, data, peer) for data, peer in sent]
            if self.steps % SERIAL_POLL_STEPS == 0:
                for robot in robots:
                    robot.serve_updates()
                if self.can_adapter is not None:
                    self._serve_serial()
            self.steps += 1
            self.time_s = self.steps * self.dt_s  # no accumulated rounding: t = n * dt

    def run_for(self, seconds: float) -> None:
        self.step(max(0, round(seconds / self.dt_s)))

    def _log_contacts(self, indices: list[int]) -> None:
        """A collision is logged once per contact: it lasts until the robot has backed off a little
        (CONTACT_RELEASE_M), so pushing on does not count again. The fleet stopped the robots."""
        fleet, ids = self.fleet, list(self.robots)
        for i in indices:
            robot = self._order[i]
            touching = fleet.contact_names(fleet.touching[i, :fleet.touching_count[i]], ids, self._remote_ids)
            for name in touching - robot.in_contact_with:
                self.collisions += 1
                self.events.append(Event(self.time_s, "collision", robot.spec.id, {
                    "with": name, "x_m": float(fleet.state["proposed_x_m"][i]),
                    "y_m": float(fleet.state["proposed_y_m"][i])}))
            near = fleet.contact_names(fleet.near[i, :fleet.near_count[i]], ids, self._remote_ids)
            robot.in_contact_with = touching | (robot.in_contact_with & near)
            if robot.in_contact_with:
                self._in_contact.add(i)
            else:
                self._in_contact.discard(i)

    # ---------------------------------------------------------------------- other shards' robots

    def shard_poses(self) -> list[list[float]]:
        """This world's robots for other shards: [id, x_m, y_m, heading_rad, linear_m_s, angular_rad_s,
        radius_m] each (set_remote_robots takes them)."""
        state = self.fleet.state
        return [[rid, *row, robot.body.radius_m] for (rid, robot), row in zip(self.robots.items(), np.stack(
            [state[name] for name in ("x_m", "y_m", "heading_rad", "linear_m_s", "angular_rad_s")], 1).tolist())]

    def set_remote_robots(self, rows: list[list[float]]) -> None:
        """Other shards' robots (their shard_poses() rows): moving obstacles in the collision checks,
        extrapolated along their twist from now on for at most REMOTE_EXTRAPOLATION_S. A robot id of
        this world's own is ignored."""
        self._remote = [row for row in rows if int(row[0]) not in self.robots]
        self._remote_ids = [int(row[0]) for row in self._remote]
        self._remote_at = np.array([(x, y, r) for _, x, y, _, _, _, r in self._remote], np.float64).reshape(-1, 3)
        self._remote_velocity = np.array([(v * np.cos(h), v * np.sin(h), 0.0) for _, _, _, h, v, _, _ in self._remote],
                                         np.float64).reshape(-1, 3)
        self._remote_heard_s = self.time_s
        self.fleet.set_others(self._remote_at)

    def remote_robots(self) -> list[dict]:
        """Other shards' robots where this world has them now (the cameras show them too)."""
        return [{"id": rid, "x_m": x, "y_m": y, "heading_rad": row[3], "linear_m_s": row[4], "angular_rad_s": row[5]}
                for rid, (x, y, _), row in zip(self._remote_ids, self.fleet.others.tolist(), self._remote)]

    def _move_remote_robots(self, now_s: float) -> None:
        elapsed_s = min(now_s - self._remote_heard_s, REMOTE_EXTRAPOLATION_S)
        np.multiply(self._remote_velocity, elapsed_s, out=self.fleet.others)
        np.add(self.fleet.others, self._remote_at, out=self.fleet.others)

    # ------------------------------------------------------------------------------------ faults

    def inject_fault(self, fault: dict) -> None:
        """A fault, as JSON-like data: {"kind": ..., "robot_id": ..., ...}; recorded in the event log.

        kinds: link (loss, latency_s, jitter_s, duplicate, reorder), link_cut (duration_s),
        reboot, battery (state_of_charge), wheel_stall (wheel: left|right, duration_s), bootloader (the
        robot resets into its ROM loader on its console pty), flash_line_noise (a byte flipped in each of
        the next `blocks` (1) flash data blocks), ota_brick (the next image flashed does not boot: the robot stays
        silent); and the
        kinds of registered fault_handlers, by prefix (camera_...: see cameras.py).
        """
        kind = fault["kind"]
        if not isinstance(kind, str):
            raise ValueError(f"a fault's kind is a name, not {kind!r}")
        handler = self.fault_handlers.get(kind.split("_", 1)[0])
        if handler is not None:  # devices other than robots (cameras) register their own kinds
            handler(fault)
            self.events.append(Event(self.time_s, "fault", None,
                                     {"fault": kind, **{k: v for k, v in fault.items() if k != "kind"}}))
            return
        robot = self.robots[fault["robot_id"]]
        if kind == "link":
            for name in ("loss", "latency_s", "jitter_s", "duplicate", "reorder"):
                if name in fault:
                    setattr(robot.link.faults, name, float(fault[name]))
        elif kind == "link_cut":
            robot.link.faults.cut_until_s = self.time_s + float(fault["duration_s"])
        elif kind == "reboot":
            robot.firmware.boot()
        elif kind == "battery":
            robot.body.state_of_charge = float(fault["state_of_charge"])
        elif kind == "wheel_stall":
            robot.body.stall(fault["wheel"], self.time_s + float(fault["duration_s"]))
        elif kind == "bootloader":
            robot.enter_bootloader()
        elif kind == "flash_line_noise":
            robot.flash.bootloader.loader.corrupt_blocks = int(fault.get("blocks", 1))
        elif kind == "ota_brick":
            robot.bricked = True
        else:
            raise ValueError(f"unknown fault kind {kind!r}")
        self.events.append(Event(self.time_s, "fault", robot.spec.id,
                                 {"fault": kind, **{k: v for k, v in fault.items() if k not in ("kind", "robot_id")}}))

    def schedule_fault(self, at_s: float, fault: dict) -> None:
        """A fault to inject when sim time reaches at_s (fault scripts); reset() schedules it again."""
        self._schedule_order += 1
        self._script.append((at_s, self._schedule_order, fault))
        heapq.heappush(self._scheduled, (at_s, self._schedule_order, fault))

    def inject_packet(self, robot_id: int, data: bytes, peer: Peer) -> None:
        """Delivers a datagram to a robot's link as if a host had sent it now (lockstep scripts)."""
        self.robots[robot_id].link.inject(data, peer, self.time_s)

    # ------------------------------------------------------------------------------ ground truth

    def ground_truth(self) -> dict:
        return {
            "t_s": self.time_s,
            "robots": [{
                "id": rid, "x_m": r.body.pose.x_m, "y_m": r.body.pose.y_m, "heading_rad": r.body.pose.heading_rad,
                "linear_m_s": r.body.linear_m_s, "angular_rad_s": r.body.angular_rad_s,
                "radius_m": r.body.radius_m, "wheel_rad_s": r.body.wheel_speeds_rad_s,
                "duty": list(r.duty), "battery_v": r.body.battery_v,
                "udp": "%s:%d" % r.link.address if r.link.address else None,
                "link_dropped": {"to_robot": r.link.to_robot.dropped, "to_host": r.link.to_host.dropped},
            } for rid, r in self.robots.items()],
            "collisions": self.collisions,
        }

    def close(self) -> None:
        if self._sockets is not None:
            self._sockets.close()
        if self._ota is not None:
            self._ota.close()
        for robot in self.robots.values():
            robot.close()
        if self.can_adapter is not None:
            self.can_adapter.close()
        if self._scratch is not None:
            self._scratch.cleanup()
