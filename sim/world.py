"""The physical world: robot kinematics, collisions, sensors and coverage, batched.

One :class:`World` holds ``W`` independent worlds (episodes) on the same map, each with ``N``
robots; :meth:`World.step` advances all of them with one call. Arrays are shaped ``(W, N)``.

Units: metres, radians, seconds. The default robot (``RobotSpec``) is a 4 cm-radius wheeled
robot driving at most 0.1 m/s or turning at most 90 deg/s, with a 0.5 s control period, so a
step moves it at most one 5 cm cell. Per step a robot either drives straight or rotates in
place, never both (the paper's robot). A drive that would overlap an obstacle or another robot
does not happen at all and raises a collision the robot senses in its next observation.

The world does no I/O and knows nothing of agents or the runtime. Robots never receive their
absolute pose: :class:`Observation` holds only what their sensors give.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarmrt.sim import kernels, rng
from swarmrt.sim.geometry import BlockedField, blocked_field
from swarmrt.sim.kernels import DRIVE, IDLE, NO_TARGET, ROTATE, wrap_angle
from swarmrt.sim.maps import GridMap
from swarmrt.sim.rng import Stream

__all__ = ["DRIVE", "IDLE", "NO_TARGET", "ROTATE", "Observation", "RobotSpec", "SensorSpec",
           "World", "spawn_poses", "wrap_angle"]


@dataclass(frozen=True)
class RobotSpec:
    """The robot body and its motion limits."""

    radius: float = 0.04
    """Body radius (m)."""
    max_speed: float = 0.1
    """Maximum straight-line speed (m/s)."""
    max_turn_rate: float = np.pi / 2
    """Maximum in-place turning rate (rad/s)."""
    dt: float = 0.5
    """Control period: simulated seconds per step."""
    slip: float = 0.0
    """Relative std of wheel slip: executed motion = commanded * (1 + slip * N(0, 1))."""

    @property
    def max_drive(self) -> float:
        """Longest drive in one step (m)."""
        return self.max_speed * self.dt

    @property
    def max_turn(self) -> float:
        """Largest rotation in one step (rad)."""
        return self.max_turn_rate * self.dt


@dataclass(frozen=True)
class SensorSpec:
    """Sensor ranges and noise."""

    ir_range: float = 0.15
    """Forward IR maximum range, measured from the robot's front (m)."""
    ir_noise: float = 0.003
    """IR range noise std (m)."""
    uwb_range: float = 3.0
    """UWB maximum range between centres (m)."""
    uwb_noise: float = 0.01
    """UWB range noise std (m)."""
    uwb_bearing_noise: float = 0.02
    """UWB bearing and relative-heading noise std (rad)."""
    uwb_line_of_sight: bool = False
    """When true, UWB fails through obstacles."""


@dataclass
class Observation:
    """What each robot senses after a step; arrays shaped (W, N). NaN means no reading."""

    ir: np.ndarray
    """Forward IR range from the robot's front (m), NaN when nothing within range."""
    collided: np.ndarray
    """The last drive was blocked (obstacle or robot)."""
    odom_kind: np.ndarray
    """Odometry: the kind of the last executed command (DRIVE, ROTATE, IDLE)."""
    odom_value: np.ndarray
    """Odometry: the commanded distance (m) or angle (rad) clipped to the robot's limits (0 when
    IDLE or not finite), not the motion executed: a blocked drive reports its full distance
    though the robot did not move, and slip is not in it. Readers compensate with ``collided``
    (a blocked drive moved 0)."""
    uwb_target: np.ndarray
    """Robot id the UWB ranged to (NO_TARGET for none)."""
    uwb_range: np.ndarray
    """Distance to the target's centre (m), NaN when out of range or no target."""
    uwb_bearing: np.ndarray
    """Direction of the target in the robot's own frame (rad, CCW from heading)."""
    uwb_rel_heading: np.ndarray
    """Target's heading minus the robot's heading (rad)."""
    alive: np.ndarray
    """The robot is working (a failed robot stays where it is, as an obstacle)."""


class World:
    """``W`` worlds of ``N`` robots on one map, stepped together.

    Each world has its own seed; a robot's random draws depend only on (seed, robot id, step,
    stream), so a robot behaves the same whatever else shares the batch.
    """

    def __init__(self, grid: GridMap, n_robots: int, seeds, robot: RobotSpec = RobotSpec(),
                 sensors: SensorSpec = SensorSpec()) -> None:
        given = np.atleast_1d(np.asarray(seeds))
        if given.size and given.dtype.kind not in "iu":
            raise ValueError(f"seeds must be integers, got {given.dtype} {given.tolist()}")
        seeds = given.astype(np.int64)
        if n_robots < 1:
            raise ValueError(f"n_robots must be >= 1, got {n_robots}")
        if seeds.ndim != 1 or not len(seeds):
            raise ValueError(f"seeds must be one seed or a flat, non-empty list of seeds (one "
                             f"per world), got shape {seeds.shape}")
        if (seeds < 0).any():
            raise ValueError(f"seeds must be >= 0, got {seeds.tolist()}")
        self.grid = grid
        self.robot = robot
        self.sensors = sensors
        self.seeds = seeds.astype(np.uint64)
        self.n_worlds = len(seeds)
        self.n_robots = n_robots
        self.step_count = 0
        field = blocked_field(grid.occupied, grid.resolution, robot.radius)
        self._blocked = field.blocked
        self._occupied = np.ascontiguousarray(grid.occupied)
        self._explorable = np.ascontiguousarray(grid.explorable)
        self._params = self._kernel_params(field.fine)
        self.pos, self.heading = spawn_poses(grid, field, n_robots, self.seeds, robot)
        shape = (self.n_worlds, n_robots)
        self.alive = np.ones(shape, dtype=bool)
        self.explored = np.zeros((self.n_worlds, grid.rows * grid.cols), dtype=bool)
        self._explored_count = np.zeros(self.n_worlds, dtype=np.int64)
        self.collisions = np.zeros(shape, dtype=np.int64)
        self.last_obs = self._initial_observation()

    def _kernel_params(self, fine: float) -> kernels.Params:
        r, s = self.robot, self.sensors
        return kernels.Params(
            resolution=self.grid.resolution, fine=fine, radius=r.radius,
            max_drive=r.max_drive, max_turn=r.max_turn, slip=r.slip,
            drive_samples=int(np.ceil(r.max_drive / fine)) + 1,
            ir_range=s.ir_range, ir_noise=s.ir_noise, ir_samples=int(np.ceil(s.ir_range / fine)),
            uwb_range=s.uwb_range, uwb_noise=s.uwb_noise,
            uwb_bearing_noise=s.uwb_bearing_noise, uwb_line_of_sight=s.uwb_line_of_sight)

    def _empty_observation(self) -> Observation:
        shape = self.alive.shape
        nan = np.full(shape, np.nan)
        return Observation(ir=nan.copy(), collided=np.zeros(shape, dtype=bool),
                           odom_kind=np.full(shape, IDLE, dtype=np.int64),
                           odom_value=np.zeros(shape), uwb_target=np.full(shape, NO_TARGET),
                           uwb_range=nan.copy(), uwb_bearing=nan.copy(),
                           uwb_rel_heading=nan.copy(), alive=self.alive.copy())

    def _initial_observation(self) -> Observation:
        obs = self._empty_observation()
        ir_true = np.empty(self.n_robots)
        p = self._params
        for w in range(self.n_worlds):
            kernels.ir_world(self.pos[w], self.heading[w], self._occupied, p, ir_true)
            self._explored_count[w] = kernels.cover_world(
                self.pos[w], self.heading[w], self.alive[w], ir_true, self._explorable,
                self.explored[w], p)
            kernels.observe_world(self.seeds[w], 0, self.pos[w], self.heading[w], self.alive[w],
                                  obs.uwb_target[w], ir_true, self._occupied, p, obs.ir[w],
                                  obs.uwb_range[w], obs.uwb_bearing[w], obs.uwb_rel_heading[w])
        return obs

    def step(self, kind: np.ndarray, value: np.ndarray, uwb_target: np.ndarray) -> Observation:
        """Apply one command per robot, update coverage, and return the new observations.

        Args:
            kind: (W, N) integer array of DRIVE / ROTATE / IDLE.
            value: (W, N) metres for DRIVE, radians for ROTATE; clipped to the robot's limits.
            uwb_target: (W, N) integer array: robot id to range to in this observation, or
                NO_TARGET.

        Raises:
            ValueError: if a kind is none of DRIVE, ROTATE, IDLE, or kind or uwb_target is
                not an integer array.
        """
        shape = self.alive.shape
        obs = self._empty_observation()
        kind, uwb_target = np.asarray(kind), np.asarray(uwb_target)
        if kind.dtype.kind not in "iu" or uwb_target.dtype.kind not in "iu":
            raise ValueError(f"kind and uwb_target must be integer arrays (a float kind would be "
                             f"truncated), got {kind.dtype} and {uwb_target.dtype}")
        obs.odom_kind[:] = kind.reshape(shape)
        if obs.odom_kind.min() < DRIVE or obs.odom_kind.max() > IDLE:
            w, i = np.argwhere((obs.odom_kind < DRIVE) | (obs.odom_kind > IDLE))[0]
            raise ValueError(f"kind of world {w} robot {i} is {obs.odom_kind[w, i]}: use DRIVE "
                             f"({DRIVE}), ROTATE ({ROTATE}) or IDLE ({IDLE})")
        obs.uwb_target[:] = uwb_target.reshape(shape)
        value = np.asarray(value, dtype=np.float64).reshape(shape)
        kernels.step_worlds(self.seeds, self.step_count, self.pos, self.heading, self.alive,
                            obs.odom_kind, value, obs.uwb_target, self.collisions,
                            self.explored, self._explored_count, self._blocked,
                            self._occupied, self._explorable,
                            self._params, obs.collided, obs.odom_value, obs.ir, obs.uwb_range,
                            obs.uwb_bearing, obs.uwb_rel_heading)
        self.step_count += 1
        self.last_obs = obs
        return obs

    def explored_counts(self) -> np.ndarray:
        """Explored explorable cells per world, shape (W,) (counted as cells get explored)."""
        return self._explored_count.copy()

    def explored_mask(self, world: int = 0) -> np.ndarray:
        """The explored mask of one world as a (rows, cols) bool array."""
        return self.explored[world].reshape(self.grid.rows, self.grid.cols)

    def fail(self, world: int, robot: int) -> None:
        """Mark a robot failed: it stops, senses nothing, and stays as an obstacle."""
        self.alive[world, robot] = False


def spawn_poses(grid: GridMap, field: BlockedField, n_robots: int, seeds: np.ndarray,
                robot: RobotSpec) -> tuple[np.ndarray, np.ndarray]:
    """Place robots on a hexagonal lattice around the map's start, nearest places first.

    Positions are the same for every seed (a fixed deployment); headings are drawn per robot.
    """
    spacing = 2.0 * robot.radius + 0.03
    k = int(np.ceil(np.sqrt(n_robots))) + 4
    ii, jj = np.mgrid[-k : k + 1, -k : k + 1]
    x = grid.start[0] + spacing * (jj + 0.5 * (ii % 2))
    y = grid.start[1] + spacing * ii * np.sqrt(3) / 2
    cand = np.stack([x.ravel(), y.ravel()], axis=1)
    order = np.lexsort((cand[:, 0], cand[:, 1], np.hypot(*(cand - grid.start).T)))
    cand = cand[order]
    free = cand[~field.at(cand[:, 0], cand[:, 1])]
    if len(free) < n_robots:
        raise ValueError(
            f"map {grid.name!r}: only {len(free)} free spawn places near the start "
            f"{grid.start}, need {n_robots}")
    pos = np.broadcast_to(free[:n_robots], (len(seeds), n_robots, 2)).copy()
    u = rng.uniform(seeds[:, None], np.arange(n_robots)[None, :], 0, Stream.SPAWN)
    return pos, wrap_angle(2 * np.pi * u)
