"""fear_ros.robot_sim: kinematics, collisions, ray-cast laser, progress reward, seeded resets, command hold."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fear_ros.config import ConfigError
from fear_ros.robot_sim.command import CommandHold
from fear_ros.robot_sim.world import Pose, World, WorldConfig

EMPTY_ROOM = WorldConfig(obstacles="[]")
FRONT, LEFT, BACK, RIGHT = 180, 270, 0, 90  # beam indices of the default 360-beam full-circle laser


def test_driving_straight_into_a_wall_collides_at_the_predicted_step() -> None:
    world = World(EMPTY_ROOM)
    world.reset(Pose(0.02, 1.25, 0.0))
    # 0.05 m per step towards the wall at x = 2: the disc (radius 0.15) overlaps once x > 1.85,
    # i.e. after 0.02 + 0.05 k > 1.85, k = 37.
    for step in range(1, 37):
        world.step(0.5, 0.0, 0.1)
        assert not world.collided, f"collided early, at step {step}"
    world.step(0.5, 0.0, 0.1)
    assert world.collided
    assert world.pose.x == pytest.approx(0.02 + 37 * 0.05)
    stopped = world.pose
    assert world.step(0.5, 1.0, 0.1) == 0.0
    assert world.pose == stopped and world.collided and (world.linear, world.angular) == (0.0, 0.0)
    world.reset()
    assert not world.collided


def test_rotating_in_place_never_collides() -> None:
    world = World(seed=5)
    for _ in range(20):
        start = world.reset()
        for _ in range(50):
            world.step(0.0, 2.0, 0.1)
        assert not world.collided
        assert (world.pose.x, world.pose.y) == (start.x, start.y)
        assert world.pose.yaw == pytest.approx(math.remainder(start.yaw + 50 * 0.2, 2 * math.pi), abs=1e-9)


def test_scan_matches_the_geometry_around_a_known_pose() -> None:
    world = World()  # default room: box [-0.5, 0.5]^2, a circle of radius 0.2 at (-0.4, 1.25)
    world.reset(Pose(0.02, 1.25, 0.0))
    ranges = world.scan()
    assert ranges.dtype == np.float32 and ranges.shape == (360,)
    assert ranges[FRONT] == pytest.approx(1.98, abs=1e-5)  # wall at x = 2
    assert ranges[LEFT] == pytest.approx(0.75, abs=1e-5)  # wall at y = 2
    assert ranges[RIGHT] == pytest.approx(0.75, abs=1e-5)  # top of the box at y = 0.5
    assert ranges[BACK] == pytest.approx(0.22, abs=1e-5)  # circle surface at x = -0.2
    world.reset(Pose(0.02, 1.25, math.pi / 2))
    assert world.scan()[FRONT] == pytest.approx(0.75, abs=1e-5)


def test_out_of_range_beams_use_rep_117_infinities() -> None:
    world = World(WorldConfig(range_min=0.3, range_max=1.0))
    world.reset(Pose(0.02, 1.25, 0.0))
    ranges = world.scan()
    assert ranges[FRONT] == np.inf and ranges[BACK] == -np.inf and ranges[LEFT] == pytest.approx(0.75)


def test_ray_casting_agrees_with_sphere_tracing_on_the_clearance() -> None:
    """The vectorised hits equal marching along each ray by the distance to the nearest surface."""
    world = World(seed=11)
    angles = np.linspace(-math.pi, math.pi, 37)
    for _ in range(20):
        pose = world.reset()
        cast = world.cast_rays(pose.x, pose.y, angles)
        for angle, expected in zip(angles, cast, strict=True):
            t = 0.0
            for _ in range(500):
                step = world.clearance(pose.x + t * math.cos(angle), pose.y + t * math.sin(angle))
                if step < 1e-9:
                    break
                t += step
            assert expected == pytest.approx(t, abs=1e-6)


def test_reward_is_counter_clockwise_progress_around_the_centre() -> None:
    world = World(EMPTY_ROOM)  # 10 per lap by default
    world.reset(Pose(1.0, 0.0, math.pi / 2))
    # v / w = 1 m: a circle of radius 1 around the centre, 0.03 rad per step.
    rewards = [world.step(0.3, 0.3, 0.1) for _ in range(100)]
    assert all(r > 0 for r in rewards)
    assert sum(rewards) == pytest.approx(10.0 * 3.0 / (2 * math.pi))
    assert math.hypot(world.pose.x, world.pose.y) == pytest.approx(1.0)
    world.reset(Pose(1.0, 0.0, -math.pi / 2))
    assert sum(world.step(0.3, -0.3, 0.1) for _ in range(100)) == pytest.approx(-10.0 * 3.0 / (2 * math.pi))


def test_commands_are_clipped_to_the_speed_limits() -> None:
    world = World(EMPTY_ROOM)
    world.reset(Pose(0.0, 0.0, 0.0))
    world.step(10.0, 0.0, 0.1)
    assert world.pose.x == pytest.approx(0.05) and world.linear == 0.5
    world.step(0.0, -10.0, 0.1)
    assert world.pose.yaw == pytest.approx(-0.2) and world.angular == -2.0


def test_seeded_resets_are_collision_free_and_reproducible() -> None:
    config = WorldConfig()
    margin = config.robot_radius + config.reset_clearance
    first, second = World(seed=3), World(seed=3)
    poses = [first.reset() for _ in range(200)]
    assert poses == [second.reset() for _ in range(200)]
    assert all(first.clearance(p.x, p.y) >= margin for p in poses)
    assert poses[:5] != [World(seed=4).reset() for _ in range(5)]
    with pytest.raises(ValueError, match="overlaps"):
        first.reset(Pose(0.0, 0.0, 0.0))  # inside the central box


@pytest.mark.parametrize(
    ("config", "match"),
    [
        (WorldConfig(obstacles="[{"), "not valid JSON"),
        (WorldConfig(obstacles='[{"circle": [0, 0]}]'), "obstacle 0"),
        (WorldConfig(obstacles='[{"box": [1, 0, 0, 1]}]'), "obstacle 0"),
        (WorldConfig(range_min=2.0, range_max=1.0), "exceeds"),
        (WorldConfig(robot_radius=-1.0), "robot_radius"),
        (WorldConfig(room_width=0.6, room_height=0.6), "too small"),
        (WorldConfig(obstacles='[{"box": [-2, -2, 2, 1.6]}]'), "too crowded"),
    ],
)
def test_bad_worlds_are_configuration_errors(config: WorldConfig, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        World(config)


def test_command_hold_times_out_to_zero() -> None:
    hold = CommandHold(timeout_ns=500)
    assert hold.get(0) == (0.0, 0.0)
    hold.set(0.2, -1.0, now_ns=1000)
    assert hold.get(1500) == (0.2, -1.0) and hold.get(1501) == (0.0, 0.0)
    hold.set(0.1, 0.0, now_ns=2000)
    hold.clear()
    assert hold.get(2000) == (0.0, 0.0)
