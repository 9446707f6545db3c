"""The zenoh key space: every key a floorloop process publishes, subscribes to or queries is built
here, so that a publisher and its subscribers cannot disagree on a spelling.

    floorloop/<cell>/sim/state                      JSON ground truth (World.ground_truth), every 50 ms of sim time
    floorloop/<cell>/sim/events                     JSON, one sample per event (collision, fault)
    floorloop/<cell>/sim/robots                     JSON {t_s, robots: [[id, x_m, y_m, heading_rad, linear_m_s,
        angular_rad_s, radius_m], ...]} every 10 ms of sim time: a shard's robots, which the other shards on the
        network take as moving obstacles (World.shard_poses, World.set_remote_robots)
    floorloop/<cell>/sim/control/<verb>             queryable; replies JSON {"ok": true, ...} or {"ok": false, "error": ...}
        pause | resume | step?n=N (1..100000) | reset | speed?factor=F | fault (payload: a fault as JSON, see World.inject_fault
        and EmulatedCameras.inject_fault) | truth | events | endpoints
        (a query with a non-finite number in a parameter or its payload is refused: sim_bridge/control.py)
    floorloop/<cell>/sim/clock                      JSON sim clock {time_s, paused, speed_factor, mode} (sim_bridge/clock.py)
    floorloop/<cell>/sim/clock/follower/<name>      JSON {time_s}: the sim time a follower's devices have reached
    floorloop/<cell>/sim/manipulator/state          JSON state of the MiR, UR5e, gripper, vacuum tool and stations
    floorloop/<cell>/sim/manipulator/control/<verb> queryable: fault (payload: ManipulatorCell.inject_fault) | state
        | human (payload: a [[human_walk]] table as JSON, cells/human_specs.py) | human_remove (payload {"name": ...})
        | floor_afresh (the floor's closest gaps measured from now on)
    floorloop/<cell>/camera/<name>/frame            camera frames (protocol/camera_frames.py)
    floorloop/<cell>/manipulator/camera/<name>/frame  the manipulator's wrist 2D camera frames (protocol/camera_frames.py)
    floorloop/<cell>/manipulator/depth/<name>/frame   the manipulator's ToF depth frames (protocol/depth_frames.py)
    floorloop/<cell>/base/<base>/scan/<scanner>       a mobile base's 2D laser scans (protocol/laser_scans.py)

<cell> is the cell's name (its file's stem, e.g. "default"). A shard of a cell (floorloop sim --robots IDS --shard NAME)
serves its sim/ keys under its shard's name instead; its cameras stay under the cell's. A real cell has only the camera keys:
the sim/ keys are the emulator's (ground truth and fault injection). Any <cell>, <name> or <verb>
may be "*" in a subscription or a query (e.g. every shard's sim/control/truth).
"""
from __future__ import annotations

ROOT = "floorloop"


def _cell(cell: str) -> str:
    if not cell or "/" in cell:
        raise ValueError(f"a cell name is one key chunk, not {cell!r}")
    return f"{ROOT}/{cell}"


def everything() -> str:
    """Every floorloop key (access control rules)."""
    return f"{ROOT}/**"


def sim_all(cell: str = "*") -> str:
    """Every sim/ key of the cell (access control rules)."""
    return f"{_cell(cell)}/sim/**"


def sim_state(cell: str) -> str:
    return f"{_cell(cell)}/sim/state"


def sim_events(cell: str) -> str:
    return f"{_cell(cell)}/sim/events"


def sim_robots(cell: str = "*") -> str:
    return f"{_cell(cell)}/sim/robots"


def sim_control(cell: str, verb: str = "*") -> str:
    return f"{_cell(cell)}/sim/control/{verb}"


def sim_clock(cell: str) -> str:
    return f"{_cell(cell)}/sim/clock"


def sim_clock_follower(cell: str, follower: str = "*") -> str:
    return f"{_cell(cell)}/sim/clock/follower/{follower}"


def manipulator_state(cell: str) -> str:
    return f"{_cell(cell)}/sim/manipulator/state"


def manipulator_control(cell: str, verb: str = "*") -> str:
    return f"{_cell(cell)}/sim/manipulator/control/{verb}"


def camera_frame(cell: str = "*", camera: str = "*") -> str:
    return f"{_cell(cell)}/camera/{camera}/frame"


def arm_camera_frame(cell: str = "*", camera: str = "*") -> str:
    """The manipulator's 2D cameras (apart from the overhead ones, which the fleet's vision takes)."""
    return f"{_cell(cell)}/manipulator/camera/{camera}/frame"


def depth_frame(cell: str = "*", camera: str = "*") -> str:
    return f"{_cell(cell)}/manipulator/depth/{camera}/frame"


def laser_scan(cell: str = "*", base: str = "*", scanner: str = "*") -> str:
    """A mobile base's 2D laser scanners (the MiR's safety scanners: base "mir"; a tilting mount's scanner)."""
    return f"{_cell(cell)}/base/{base}/scan/{scanner}"


def cell_of(key: str) -> str:
    """The <cell> chunk of a floorloop key: which cell (or shard) a sample or a reply came from."""
    root, cell, *_ = str(key).split("/")
    if root != ROOT:
        raise ValueError(f"{key!r} is not a floorloop key")
    return cell
