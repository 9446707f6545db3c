"""Collision avoidance between robots that all move at once: a barrier-certificate safety filter
(as the Robotarium runs it), centralised on the host.

Each robot's point a look-ahead distance l in front of its axle moves as a single integrator:
for a twist (v, w) its velocity is u = v f + w l n (f its front, n its left), and any u is reachable.
The filter changes the robots' desired u as little as possible (least squares) subject to, for
every pair, h = |p_i - p_j|^2 - d^2 with dh/dt >= -gamma h (so h >= 0 is never left), and the same
against obstacles, walls and robots that are not being driven (those take no share of the effort:
an undriven robot's measured twist gives its look-ahead point's velocity v_j, and the pair's condition
is on the relative velocity, -2 d . (u_i - v_j) <= gamma h; as it may change its velocity before the
next call, a moving one is also allowed others_accel_m_s2 times others_time_s of any direction, which
takes 2 |d| of that off the bound; a standing one (twist 0) is a fixed point, as it always was),
and each velocity within the robots' speed (robots already closer than the safety distance would
otherwise be told to part at any speed the constraints ask for).

The quadratic programme is solved exactly, and only where it binds (30 or 100 robots at 50 Hz):
- constraint generation: the programme is first solved over the constraints the desired velocities
  break; any other constraint the solution breaks is added and it is solved again, until the
  solution keeps every constraint, so it is the solution of the whole programme (a constraint
  between robots metres apart never binds and costs one vectorised check);
- decomposition: the programme separates into the clusters of robots linked by those constraints
  (the connected components), each solved on its own;
- each cluster is a least-distance programme, solved by Lawson and Hanson's reduction to
  non-negative least squares (scipy's NNLS: an active-set method that ends in finitely many steps).
  Constraints that cannot all hold (robots already closer than the safety distance, against a
  wall) are softened with a heavily weighted slack, so the robots get as close as they can to
  keeping them.

A robot whose constraints hold it nearly still while it wants to move is in a deadlock (two
robots nose to nose in a symmetric swap): it then keeps to the right, turning its desired velocity
clockwise for a while, as both robots of a head-on pair do, so they pass each other.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import nnls

from floorloop.host.path_planner import Box

VIOLATION_TOLERANCE = 1e-9   # m^2/s: a constraint broken by less than this counts as kept
MAX_GENERATION_ROUNDS = 50   # then every constraint at once (never reached in practice)
SOFT_SLACK_SCALE = 0.1       # infeasible clusters: a slack s (m^2/s) costs (s / this)^2 against |u - u desired|^2
INFEASIBLE_RESIDUAL = 1e-14  # NNLS residual below this: the cluster's constraints cannot all hold


@dataclass(frozen=True)
class AvoidanceSettings:
    look_ahead_m: float = 0.05
    safety_distance_m: float = 0.32      # between look-ahead points: bodies 0.14 m square stay >= 0.2 m apart
    obstacle_clearance_m: float = 0.11   # a look-ahead point's distance to boxes and walls
    gamma_per_s: float = 4.0
    # each component of a look-ahead point's velocity: robots that start inside each other's safety
    # distance are pushed apart no faster than a robot can drive (the N20 wheels: 0.67 m/s)
    max_speed_m_s: float = 0.5
    max_turn_rad_s: float = 2.0
    stall_ratio: float = 0.3             # |u| / |u desired| below this counts as held still
    stall_time_s: float = 0.4
    keep_right_rad: float = math.radians(60)
    keep_right_time_s: float = 1.2
    # What a moving undriven robot (an opponent, another fleet's base) may do to its velocity within
    # others_time_s (None: the filter's time scale 1 / gamma): each pair constraint with it is kept for
    # any velocity within others_accel_m_s2 x that of the measured one. 0: its measured velocity only.
    others_accel_m_s2: float = 0.0
    others_time_s: float | None = None


@dataclass(frozen=True)
class RobotMotion:
    x_m: float
    y_m: float
    heading_rad: float
    # driven: the twist it wants; not driven: its measured twist (0, the default, counts it as standing)
    linear_m_s: float = 0.0
    angular_rad_s: float = 0.0
    driven: bool = True


@dataclass
class _Deadlock:
    stalled_since_s: float | None = None
    keep_right_until_s: float = -math.inf


@dataclass
class FilterStats:
    """What the last filter() call solved: to see that the programme stays small as the fleet grows."""
    constraints: int = 0        # of the whole programme
    solved_constraints: int = 0  # in the clusters solved (the ones that bind, and the generated ones)
    clusters: int = 0           # clusters with at least one constraint
    largest_cluster: int = 0    # robots
    rounds: int = 0             # constraint generation rounds
    infeasible_clusters: int = 0


@dataclass
class _Rows:
    """Constraints row . u <= bound, each on one driven robot (first) or two (second >= 0): the row is
    first_coef . u_first + second_coef . u_second."""
    first: np.ndarray        # (m,) driven index
    second: np.ndarray       # (m,) driven index, -1: none
    first_coef: np.ndarray   # (m, 2)
    second_coef: np.ndarray  # (m, 2), zero where second is -1
    bound: np.ndarray        # (m,)

    def excess(self, u: np.ndarray) -> np.ndarray:
        """row . u - bound for every row (u: (n, 2)); > 0 is broken."""
        return (np.einsum("ij,ij->i", self.first_coef, u[self.first])
                + np.einsum("ij,ij->i", self.second_coef, u[np.maximum(self.second, 0)]) - self.bound)


@dataclass
class SafetyFilter:
    arena_length_m: float
    arena_width_m: float
    obstacles: list[Box]
    settings: AvoidanceSettings = AvoidanceSettings()
    _deadlocks: dict[int, _Deadlock] = field(default_factory=dict)
    stats: FilterStats = field(default_factory=FilterStats)
    velocities: dict[int, np.ndarray] = field(default_factory=dict)  # the last filter()'s look-ahead velocities

    def __post_init__(self):
        self._boxes = np.array([[b.x_min_m, b.y_min_m, b.x_max_m, b.y_max_m] for b in self.obstacles],
                               dtype=float).reshape(-1, 4)

    def point(self, robot: RobotMotion) -> np.ndarray:
        l = self.settings.look_ahead_m
        return np.array([robot.x_m + l * math.cos(robot.heading_rad), robot.y_m + l * math.sin(robot.heading_rad)])

    def filter(self, robots: dict[int, RobotMotion], now_s: float) -> dict[int, tuple[float, float]]:
        """The safe twist of each driven robot."""
        ids = sorted(robots)
        driven_ids = [i for i in ids if robots[i].driven]
        if not driven_ids:
            self.stats = FilterStats()
            return {}
        s = self.settings
        motions = [robots[i] for i in ids]
        pose = np.array([(m.x_m, m.y_m, m.heading_rad) for m in motions]).reshape(-1, 3)
        is_driven = np.array([m.driven for m in motions])
        cos, sin = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        points = pose[:, :2] + s.look_ahead_m * np.column_stack([cos, sin])
        at = np.flatnonzero(is_driven)  # the driven robots' places in ids
        c, sn = cos[at], sin[at]
        # Each look-ahead point's velocity from its robot's twist: the wanted one of a driven robot, the
        # measured one of an undriven robot (0 for a standing one).
        twists = np.array([(m.linear_m_s, m.angular_rad_s) for m in motions]).reshape(-1, 2)
        point_velocity = np.column_stack([twists[:, 0] * cos - twists[:, 1] * s.look_ahead_m * sin,
                                          twists[:, 0] * sin + twists[:, 1] * s.look_ahead_m * cos])
        wanted = point_velocity[at]
        preferred = np.array([self._keep_right(i, wanted[k], now_s) for k, i in enumerate(driven_ids)])
        rows = self._constraints(points, is_driven, at, np.where(is_driven[:, None], 0.0, point_velocity))
        u = self._solve(preferred, rows)
        safe_speed, wanted_speed = np.hypot(u[:, 0], u[:, 1]), np.hypot(wanted[:, 0], wanted[:, 1])
        untouched = np.all(np.abs(u - wanted) <= 1e-9 + 1e-5 * np.abs(wanted), axis=1)  # np.allclose's test
        linear = c * u[:, 0] + sn * u[:, 1]
        angular = np.clip((-sn * u[:, 0] + c * u[:, 1]) / s.look_ahead_m, -s.max_turn_rad_s, s.max_turn_rad_s)
        self.velocities = {i: u[k] for k, i in enumerate(driven_ids)}  # as solved, before the turn limit
        result = {}
        for k, i in enumerate(driven_ids):
            self._watch_stall(i, float(wanted_speed[k]), float(safe_speed[k]), now_s)
            result[i] = ((robots[i].linear_m_s, robots[i].angular_rad_s) if untouched[k]
                         else (float(linear[k]), float(angular[k])))
        return result

    # ------------------------------------------------------------------------------ the programme

    def _constraints(self, points: np.ndarray, is_driven: np.ndarray, at: np.ndarray,
                     moving: np.ndarray | None = None) -> _Rows:
        """Every constraint of the programme: each pair with a driven robot once, then each driven
        robot's nearby walls and obstacles. moving: each robot's look-ahead point velocity if it is
        undriven and moves (zero rows otherwise)."""
        s = self.settings
        count = len(points)
        driven_index = np.full(count, -1)
        driven_index[at] = np.arange(len(at))
        k = np.arange(count)
        pair = is_driven[:, None] & (k[:, None] != k[None, :]) & (~is_driven[None, :] | (k[:, None] < k[None, :]))
        a, b = np.nonzero(pair)
        d = points[a] - points[b]
        h = np.einsum("ij,ij->i", d, d) - s.safety_distance_m ** 2
        second = driven_index[b]
        first_coef, second_coef = -2 * d, np.where((second >= 0)[:, None], 2 * d, 0.0)
        pair_bound = s.gamma_per_s * h
        if moving is not None and np.any(moving[b]):
            # dh/dt = 2 d . (u_i - v_j) >= -gamma h with v_j within others_accel x time of the measured one
            v = moving[b]
            spread = s.others_accel_m_s2 * (1.0 / s.gamma_per_s if s.others_time_s is None else s.others_time_s)
            room = np.where(np.any(v != 0.0, axis=1), spread * np.hypot(d[:, 0], d[:, 1]), 0.0)
            pair_bound = pair_bound - 2 * np.einsum("ij,ij->i", d, v) - 2 * room
        robot, normal, distance = self._boundaries(points[at])
        boundary_h = distance ** 2 - s.obstacle_clearance_m ** 2
        limited = np.repeat(np.arange(len(at)), 4)  # +-x, +-y of each driven robot's velocity
        limits = np.tile([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], (len(at), 1))
        alone = len(robot) + len(limited)
        return _Rows(np.concatenate([driven_index[a], robot, limited]), np.concatenate([second, np.full(alone, -1)]),
                     np.vstack([first_coef, -2 * distance[:, None] * normal, limits]),  # d(distance^2)/dp = 2 distance normal
                     np.vstack([second_coef, np.zeros((alone, 2))]),
                     np.concatenate([pair_bound, s.gamma_per_s * boundary_h, np.full(len(limited), s.max_speed_m_s)]))

    def _boundaries(self, p: np.ndarray):
        """(robot, outward normal, distance) from each wall and obstacle near each point, as arrays."""
        near = 3 * self.settings.obstacle_clearance_m
        wall_distance = np.column_stack([p[:, 0], self.arena_length_m - p[:, 0], p[:, 1], self.arena_width_m - p[:, 1]])
        wall_normal = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
        robot, wall = np.nonzero(wall_distance < near)
        robots, normals, distances = [robot], [wall_normal[wall]], [np.maximum(wall_distance[robot, wall], 1e-6)]
        if len(self._boxes):
            nearest = np.stack([np.clip(p[:, None, 0], self._boxes[None, :, 0], self._boxes[None, :, 2]),
                                np.clip(p[:, None, 1], self._boxes[None, :, 1], self._boxes[None, :, 3])], axis=-1)
            offset = p[:, None, :] - nearest  # (n, boxes, 2)
            distance = np.hypot(offset[..., 0], offset[..., 1])
            robot, box = np.nonzero((distance > 1e-9) & (distance < near))
            robots.append(robot)
            normals.append(offset[robot, box] / distance[robot, box, None])
            distances.append(distance[robot, box])
        return np.concatenate(robots), np.vstack(normals).reshape(-1, 2), np.concatenate(distances)

    def _solve(self, preferred: np.ndarray, rows: _Rows) -> np.ndarray:
        """argmin |u - preferred|^2 subject to every row, by constraint generation over clusters."""
        n = len(preferred)
        stats = FilterStats(constraints=len(rows.bound))
        u = preferred.copy()
        working = rows.excess(u) > VIOLATION_TOLERANCE
        solved: dict[tuple[int, ...], tuple[int, ...]] = {}  # cluster's robots -> its rows, as last solved
        clusters: list[tuple[int, ...]] = []
        while working.any():
            stats.rounds += 1
            if stats.rounds > MAX_GENERATION_ROUNDS:
                working[:] = True
            members = np.flatnonzero(working)
            linked = members[rows.second[members] >= 0]
            label = _components(n, rows.first[linked].tolist(), rows.second[linked].tolist())
            row_label = label[rows.first[members]]
            clusters = [tuple(np.flatnonzero(label == cluster)) for cluster in np.unique(row_label)]
            for cluster, robots in zip(np.unique(row_label), clusters):
                cluster_rows = tuple(members[row_label == cluster])
                if solved.get(robots) == cluster_rows:
                    continue  # nothing new in this cluster since it was solved
                solved[robots] = cluster_rows
                u[list(robots)], feasible = _least_distance(preferred, rows, list(robots), list(cluster_rows))
                stats.infeasible_clusters += not feasible
            broken = ~working & (rows.excess(u) > VIOLATION_TOLERANCE)
            if not broken.any() or working.all():
                break
            working |= broken
        stats.solved_constraints = int(working.sum())
        stats.clusters = len(clusters)
        stats.largest_cluster = max((len(r) for r in clusters), default=0)
        self.stats = stats
        return u

    # ------------------------------------------------------------------------------ deadlocks

    def _keep_right(self, robot_id: int, wanted: np.ndarray, now_s: float) -> np.ndarray:
        if now_s >= self._deadlocks.setdefault(robot_id, _Deadlock()).keep_right_until_s:
            return wanted
        a = -self.settings.keep_right_rad
        return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) @ wanted

    def _watch_stall(self, robot_id: int, wanted_speed: float, safe_speed: float, now_s: float) -> None:
        state = self._deadlocks[robot_id]
        held = wanted_speed > 0.02 and safe_speed < self.settings.stall_ratio * wanted_speed
        if not held:
            state.stalled_since_s = None
            return
        if state.stalled_since_s is None:
            state.stalled_since_s = now_s
        if now_s - state.stalled_since_s >= self.settings.stall_time_s and now_s >= state.keep_right_until_s:
            state.keep_right_until_s = now_s + self.settings.keep_right_time_s
            state.stalled_since_s = None

    def keeping_right(self, robot_id: int, now_s: float) -> bool:
        state = self._deadlocks.get(robot_id)
        return state is not None and now_s < state.keep_right_until_s


def _components(n: int, a: list[int], b: list[int]) -> np.ndarray:
    """The connected component of each of n nodes linked by the edges a[k]-b[k] (union-find: a few
    edges a tick, where a sparse graph's set-up would cost more than the search)."""
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in zip(a, b):
        ri, rj = root(i), root(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    return np.array([root(i) for i in range(n)])


def _least_distance(preferred: np.ndarray, rows: _Rows, robots: list[int], members: list[int]) -> tuple[np.ndarray, bool]:
    """The cluster's velocities (len(robots), 2) nearest preferred under its rows, and whether the rows
    could all hold. Least distance programming (Lawson & Hanson, ch. 23): min |x| subject to
    G x >= h is min |E z - f| over z >= 0 with E = [G^T; h^T], f = (0, ..., 0, 1); then x = -r[:-1] / r[-1]
    for the residual r = E z - f, and r = 0 says no x keeps every row."""
    place = {robot: k for k, robot in enumerate(robots)}
    m, n = len(members), 2 * len(robots)
    a = np.zeros((m, n))
    for k, row in enumerate(members):
        j = 2 * place[int(rows.first[row])]
        a[k, j:j + 2] = rows.first_coef[row]
        second = int(rows.second[row])
        if second >= 0:
            j = 2 * place[second]
            a[k, j:j + 2] += rows.second_coef[row]
    p = preferred[robots].reshape(-1)
    # a (p + x) <= bound  <=>  -a x >= a p - bound
    g, h = -a, a @ p - rows.bound[members]
    x, feasible = _ldp(g, h)
    if not feasible:  # slack sigma on each row, a (p + x) - scale sigma <= bound, costs |sigma|^2
        x = _ldp(np.hstack([g, SOFT_SLACK_SCALE * np.eye(m)]), h)[0][:n]
    return (p + x).reshape(-1, 2), feasible


def _ldp(g: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, bool]:
    n = g.shape[1]
    e = np.vstack([g.T, h[None, :]])
    f = np.zeros(n + 1)
    f[-1] = 1.0
    z, _ = nnls(e, f, maxiter=50 * e.shape[1] + 100)
    r = e @ z - f
    if -r[-1] < INFEASIBLE_RESIDUAL:
        return np.zeros(n), False
    return -r[:-1] / r[-1], True
