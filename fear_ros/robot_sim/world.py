"""A differential-drive robot in a rectangular room with circular and box obstacles (pure numpy, no ROS).

Geometry
    The room is ``[-room_width/2, room_width/2] x [-room_height/2, room_height/2]`` metres, centred
    on the origin; obstacles are circles ``{"circle": [x, y, radius]}`` and axis-aligned boxes
    ``{"box": [x_min, y_min, x_max, y_max]}``. The robot is a disc of ``robot_radius`` with the
    laser at its centre.

Kinematics
    A unicycle: each :meth:`World.step` applies ``(linear, angular)`` (clipped to the speed
    limits) for ``dt`` seconds, integrated exactly along the arc. A step ends in a collision when
    the robot's disc then overlaps a wall or an obstacle (clearance < radius); the robot stays where
    it is, stopped, and :attr:`World.collided` stays true until :meth:`World.reset`. Moves per step
    are far shorter than the radius at the default limits, so nothing is tunnelled through.

Laser
    ``num_beams`` beams over ``scan_fov`` radians, the first at ``-scan_fov/2`` (behind the robot
    for a full circle; beam ``num_beams // 2`` looks straight ahead when ``scan_fov`` is 2π).
    Ranges are ray-cast against walls, circles and boxes at once (beams x obstacles arrays), plus
    optional Gaussian noise; as real drivers report (REP 117), no return within ``range_max`` is
    ``+inf`` and an object closer than ``range_min`` is ``-inf``.

Task reward
    Progress around the room centre: the counter-clockwise angle the robot's position swept in the
    step, ``reward_per_lap`` for a full lap (clockwise driving is negative, a collision step still
    counts its progress, a stopped robot earns nothing).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from fear_ros.config import ConfigError, WorldConfig, validate

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Pose:
    """Planar pose: position in metres, heading ``yaw`` in radians (counter-clockwise from +x)."""

    x: float
    y: float
    yaw: float


def parse_obstacles(text: str) -> tuple[np.ndarray, np.ndarray]:
    """``(circles (K, 3), boxes (M, 4))`` from the ``obstacles`` JSON; :class:`ConfigError` on bad input."""
    try:
        entries = json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(f"parameter 'obstacles' is not valid JSON: {err}") from None
    if not isinstance(entries, list):
        raise ConfigError("parameter 'obstacles' must be a JSON list")
    circles, boxes = [], []
    for i, entry in enumerate(entries):
        kind, values = next(iter(entry.items())) if isinstance(entry, dict) and len(entry) == 1 else (None, None)
        numbers = isinstance(values, list) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values
        )
        if kind == "circle" and numbers and len(values) == 3 and values[2] > 0:
            circles.append(values)
        elif kind == "box" and numbers and len(values) == 4 and values[0] < values[2] and values[1] < values[3]:
            boxes.append(values)
        else:
            raise ConfigError(
                f"obstacle {i} must be {{'circle': [x, y, radius > 0]}} or "
                f"{{'box': [x_min, y_min, x_max > x_min, y_max > y_min]}}, got {entry!r}"
            )
    return np.array(circles, dtype=np.float64).reshape(-1, 3), np.array(boxes, dtype=np.float64).reshape(-1, 4)


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped into [-π, π)."""
    return (angle + math.pi) % _TWO_PI - math.pi


class World:
    """The simulation state and its step; all randomness (reset poses, noise) comes from ``seed``."""

    def __init__(self, config: WorldConfig | None = None, seed: int = 0) -> None:
        self.config = config = WorldConfig() if config is None else config
        validate(config)
        if config.range_min > config.range_max:
            raise ConfigError(f"range_min {config.range_min} exceeds range_max {config.range_max}")
        self.circles, self.boxes = parse_obstacles(config.obstacles)
        self.half_width, self.half_height = config.room_width / 2.0, config.room_height / 2.0
        self.angle_increment = config.scan_fov / config.num_beams
        self.angle_min = -config.scan_fov / 2.0
        self.beam_angles = self.angle_min + self.angle_increment * np.arange(config.num_beams)
        self.rng = np.random.default_rng(seed)
        self.pose = Pose(0.0, 0.0, 0.0)
        self.linear = self.angular = 0.0  # the velocity applied in the last step
        self.collided = False
        self.reset()

    def reset(self, pose: Pose | None = None) -> Pose:
        """Place the robot at ``pose`` or, by default, at a random pose with ``reset_clearance`` to spare.

        An explicit pose must be collision-free (``ValueError`` otherwise).
        """
        if pose is None:
            pose = self._random_free_pose()
        elif self.collides(pose.x, pose.y):
            raise ValueError(f"{pose} overlaps a wall or an obstacle")
        self.pose = Pose(float(pose.x), float(pose.y), wrap_angle(float(pose.yaw)))
        self.linear = self.angular = 0.0
        self.collided = False
        return self.pose

    def step(self, linear: float, angular: float, dt: float) -> float:
        """Drive with ``(linear, angular)`` for ``dt`` seconds; returns the task reward of the step.

        After a collision the robot no longer moves (reward 0) until :meth:`reset`.
        """
        if self.collided:
            self.linear = self.angular = 0.0
            return 0.0
        config = self.config
        v = float(np.clip(linear, -config.max_linear_speed, config.max_linear_speed))
        w = float(np.clip(angular, -config.max_angular_speed, config.max_angular_speed))
        x, y, yaw = self.pose.x, self.pose.y, self.pose.yaw
        if abs(w) < 1e-9:
            x_new, y_new = x + v * math.cos(yaw) * dt, y + v * math.sin(yaw) * dt
        else:  # exact integration along the arc of radius v / w
            x_new = x + v / w * (math.sin(yaw + w * dt) - math.sin(yaw))
            y_new = y - v / w * (math.cos(yaw + w * dt) - math.cos(yaw))
        progress = wrap_angle(math.atan2(y_new, x_new) - math.atan2(y, x))
        self.pose = Pose(x_new, y_new, wrap_angle(yaw + w * dt))
        self.linear, self.angular = v, w
        if self.collides(x_new, y_new):
            self.collided = True
            self.linear = self.angular = 0.0
        return config.reward_per_lap * progress / _TWO_PI

    def clearance(self, x: float, y: float) -> float:
        """Distance from the point to the nearest wall or obstacle surface (negative inside one)."""
        distances = [x + self.half_width, self.half_width - x, y + self.half_height, self.half_height - y]
        if len(self.circles):
            distances.append(
                float((np.hypot(x - self.circles[:, 0], y - self.circles[:, 1]) - self.circles[:, 2]).min())
            )
        if len(self.boxes):
            boxes = self.boxes
            dx = np.maximum(np.maximum(boxes[:, 0] - x, x - boxes[:, 2]), 0.0)
            dy = np.maximum(np.maximum(boxes[:, 1] - y, y - boxes[:, 3]), 0.0)
            depth = np.minimum(
                np.minimum(x - boxes[:, 0], boxes[:, 2] - x), np.minimum(y - boxes[:, 1], boxes[:, 3] - y)
            )
            distances.append(float(np.where((dx == 0) & (dy == 0), -depth, np.hypot(dx, dy)).min()))
        return min(distances)

    def collides(self, x: float, y: float) -> bool:
        """Whether the robot's disc centred at (x, y) overlaps a wall or an obstacle."""
        return self.clearance(x, y) < self.config.robot_radius

    def scan(self) -> np.ndarray:
        """One laser scan from the current pose: float32 ranges with ±inf as the module docstring says."""
        config = self.config
        distances = self.cast_rays(self.pose.x, self.pose.y, self.pose.yaw + self.beam_angles)
        if config.scan_noise_std > 0:
            distances = distances + self.rng.normal(0.0, config.scan_noise_std, distances.shape)
        ranges = distances.astype(np.float32)
        ranges[distances > config.range_max] = np.inf
        ranges[distances < config.range_min] = -np.inf
        return ranges

    def cast_rays(self, x: float, y: float, angles: np.ndarray) -> np.ndarray:
        """Distance along each world-frame ``angle`` from (x, y) to the first surface (float64, unclipped)."""
        dx, dy = np.cos(angles), np.sin(angles)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_x, inv_y = 1.0 / dx, 1.0 / dy
            # Walls, seen from inside: the nearer of the x and y walls the ray is heading for.
            t_x = np.where(
                dx > 0, (self.half_width - x) * inv_x, np.where(dx < 0, (-self.half_width - x) * inv_x, np.inf)
            )
            t_y = np.where(
                dy > 0, (self.half_height - y) * inv_y, np.where(dy < 0, (-self.half_height - y) * inv_y, np.inf)
            )
            nearest = np.minimum(t_x, t_y)
            if len(self.circles):
                nearest = np.minimum(nearest, self._circle_hits(x, y, dx, dy))
            if len(self.boxes):
                nearest = np.minimum(nearest, self._box_hits(x, y, inv_x, inv_y))
        return nearest

    def _circle_hits(self, x: float, y: float, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        """Nearest circle hit per ray (beams x circles quadratic |p + t d - c|² = r²); 0 from inside."""
        fx, fy, radius = x - self.circles[:, 0], y - self.circles[:, 1], self.circles[:, 2]
        b = dx[:, None] * fx[None, :] + dy[:, None] * fy[None, :]
        c = fx * fx + fy * fy - radius * radius
        discriminant = b * b - c[None, :]
        root = np.sqrt(np.maximum(discriminant, 0.0))
        near, far = -b - root, -b + root
        hit = (discriminant >= 0) & (far >= 0)
        return np.where(hit, np.maximum(near, 0.0), np.inf).min(axis=1)

    def _box_hits(self, x: float, y: float, inv_x: np.ndarray, inv_y: np.ndarray) -> np.ndarray:
        """Nearest box hit per ray (slab method, beams x boxes); 0 from inside."""
        boxes = self.boxes
        t1, t2 = (boxes[None, :, 0] - x) * inv_x[:, None], (boxes[None, :, 2] - x) * inv_x[:, None]
        t3, t4 = (boxes[None, :, 1] - y) * inv_y[:, None], (boxes[None, :, 3] - y) * inv_y[:, None]
        enter = np.maximum(np.minimum(t1, t2), np.minimum(t3, t4))
        leave = np.minimum(np.maximum(t1, t2), np.maximum(t3, t4))
        hit = leave >= np.maximum(enter, 0.0)
        return np.where(hit, np.maximum(enter, 0.0), np.inf).min(axis=1)

    def _random_free_pose(self) -> Pose:
        margin = self.config.robot_radius + self.config.reset_clearance
        if margin >= min(self.half_width, self.half_height):
            raise ConfigError(f"the room is too small for a robot needing {margin} m of clearance")
        for _ in range(10_000):
            x = self.rng.uniform(-self.half_width + margin, self.half_width - margin)
            y = self.rng.uniform(-self.half_height + margin, self.half_height - margin)
            if self.clearance(x, y) >= margin:
                return Pose(float(x), float(y), float(self.rng.uniform(-math.pi, math.pi)))
        raise ConfigError(f"no pose with {margin} m of clearance found in 10,000 tries: the room is too crowded")
