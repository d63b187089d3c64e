"""Clearance on the true shapes: highway-env's rotated rectangles, 0 exactly on contact."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import shapely
from highway_env.vehicle.kinematics import Vehicle

import rmpc_env  # noqa: F401  (registers the env)
from rmpc_env.traffic import StaticObstacle, clearance, clearly_separated, footprint

HL, HW = 0.5 * 4.7, 0.5 * 1.9  # ego half length / width
OL, OW = 0.5 * 4.5, 0.5 * 2.0  # obstacle half length / width


def scene(heading: float = 0.0):
    """The ego alone (no obstacle, no traffic) at (0, 4) with heading ``heading``."""
    env = gym.make("RmpcLaneChange-v0", config={"vehicles_count": 0})
    env.reset(seed=0)
    core = env.unwrapped
    core.road.objects.clear()
    core.plant.reset(np.array([0.0, 4.0, heading, 0.0, 0.0, 0.0]))
    core.vehicle._sync_from_plant()
    return env, core


def add_obstacle(core, x: float, y: float) -> StaticObstacle:
    obstacle = StaticObstacle(core.road, [x, y], 2 * OL, 2 * OW)
    core.road.objects.append(obstacle)
    return obstacle


def test_footprint_is_highway_envs_collision_polygon():
    env = gym.make("RmpcLaneChange-v0", config={"scenario": "unexpected"})
    env.reset(seed=1)
    core = env.unwrapped
    core.plant.reset(np.array([3.0, 4.0, 0.3, 0.0, 0.0, 0.0]))
    core.vehicle._sync_from_plant()
    for user in core.road.vehicles + core.road.objects:
        np.testing.assert_allclose(footprint(user), user.polygon()[:-1], rtol=0, atol=1e-12)


def test_heading_020_obstacle_ahead_left_intersects_reads_zero_and_crashes():
    # the old axis-aligned boxes read 0.25 m here while the rotated shapes overlap
    env, core = scene(heading=0.2)
    add_obstacle(core, 4.25, 4.0 + 2.2)
    assert clearance(core.road, core.vehicle) == 0.0
    _, _, terminated, _, info = env.step(np.zeros(1, np.float32))
    assert info["crashed"] and terminated and info["min_distance_m"] == 0.0


def test_parallel_boxes_at_a_known_gap():
    _, core = scene()
    add_obstacle(core, 10.0, 4.0)
    assert clearance(core.road, core.vehicle) == pytest.approx(10.0 - HL - OL, abs=1e-12)
    core.road.objects.clear()
    add_obstacle(core, 10.0, 4.0 + 3.0)  # diagonal: corner to corner
    assert clearance(core.road, core.vehicle) == pytest.approx(math.hypot(10.0 - HL - OL, 3.0 - HW - OW), abs=1e-12)


@pytest.mark.parametrize("heading", [0.1, 0.3, -0.25])
def test_rotated_box_at_a_computed_distance(heading):
    _, core = scene(heading)
    add_obstacle(core, 12.0, 4.0)
    # the ego's foremost corner (x = HL cos + HW |sin|) faces the obstacle's rear face
    expected = (12.0 - OL) - (HL * math.cos(heading) + HW * abs(math.sin(heading)))
    assert clearance(core.road, core.vehicle) == pytest.approx(expected, abs=1e-12)


def test_clearance_is_shapelys_distance_to_the_nearest_user():
    env = gym.make("RmpcLaneChange-v0", config={"scenario": "aggressive", "vehicles_count": 6})
    env.reset(seed=3)
    core = env.unwrapped
    rng = np.random.default_rng(0)
    for _ in range(40):
        env.step(rng.uniform(-0.3, 0.3, size=1).astype(np.float32))
        ego = shapely.Polygon(footprint(core.vehicle))
        others = [u for u in core.road.vehicles + core.road.objects if u is not core.vehicle]
        brute = min(ego.distance(shapely.Polygon(footprint(u))) for u in others)
        assert clearance(core.road, core.vehicle) == pytest.approx(brute, abs=1e-12)


def test_crashed_and_zero_clearance_never_disagree():
    """Scripted swerves into the obstacle, the fast vehicle and the pedestrian.

    Semantics (one traffic frame per step by default): highway-env sets ``crashed`` at a
    frame when the polygons intersect, or (``EgoVehicle.step``) one frame after its
    constant-velocity "will intersect" prediction fired. So ``clearance == 0 => crashed``
    holds exactly at the same frame; ``crashed => clearance == 0`` holds whenever the
    predicted contact happens (it did in every episode here). Where it would not, the
    clearance one frame before the crash is at most the relative displacement over a frame.
    """
    crashes = 0
    for scenario in ("normal", "aggressive", "unexpected"):
        env = gym.make("RmpcLaneChange-v0", config={"scenario": scenario, "randomize_scenario": True})
        for seed in range(8):
            rng = np.random.default_rng(seed)
            t0, a, n = rng.uniform(0.5, 5.0), rng.uniform(-0.6, 0.0), int(rng.integers(5, 30))
            _, info = env.reset(seed=seed)
            reached_zero, done = False, False
            while not done:
                t = info["time_s"]
                act = a if t0 <= t < t0 + 0.05 * n else (-a if t0 + 0.05 * n <= t < t0 + 0.1 * n else 0.0)
                _, _, terminated, truncated, info = env.step(np.array([act], np.float32))
                done = terminated or truncated
                reached_zero |= info["min_distance_m"] <= 1e-9
                assert reached_zero == info["crashed"], (scenario, seed, info["time_s"])
            crashes += info["crashed"]
    assert crashes >= 3  # the check saw collisions


def test_clearly_separated_only_where_highway_env_finds_no_collision_now_or_next():
    """Random nearby pairs of moving rectangles: ``clearly_separated`` is true only where
    highway-env's separating-axis test says "not intersecting" and "will not intersect"
    (so skipping it changes nothing), and it is true for most pairs that are apart."""
    rng = np.random.default_rng(5)
    road = None  # no lanes needed
    said_apart = hwe_apart = 0
    for _ in range(3000):
        a = Vehicle(road, rng.uniform(-3, 3, 2), heading=rng.uniform(-0.6, 0.6), speed=rng.uniform(0, 30))
        b = Vehicle(
            road,
            rng.uniform(-3, 3, 2) + np.array([rng.uniform(-6, 6), 0.0]),
            heading=rng.uniform(-3.2, 3.2),
            speed=rng.uniform(0, 30),
        )
        a.LENGTH, a.WIDTH = rng.uniform(0.5, 6.0), rng.uniform(0.5, 2.5)
        b.LENGTH, b.WIDTH = rng.uniform(0.5, 6.0), rng.uniform(0.5, 2.5)
        a.diagonal, b.diagonal = math.hypot(a.LENGTH, a.WIDTH), math.hypot(b.LENGTH, b.WIDTH)
        dt = float(rng.choice([0.0, 0.05, 0.2]))
        intersecting, will_intersect, _ = a._is_colliding(b, dt)
        apart = clearly_separated(a, b, dt)
        if apart:
            assert not intersecting and not will_intersect, (a.position, a.heading, b.position, b.heading, dt)
        said_apart += apart
        hwe_apart += not intersecting and not will_intersect
    assert hwe_apart > 500
    assert said_apart >= 0.99 * hwe_apart
