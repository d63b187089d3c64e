"""Road users cost linear time: the far-behind ones are removed, collisions and neighbours are not all-pairs.

The sweep and the bisection are checked against highway-env's all-pairs loop and linear scan on
crowded roads (ties in ``x`` included): the same calls in the same order, the same neighbours.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rmpc_env  # noqa: F401  (registers RmpcLaneChange-v0)
from rmpc_env.spec import ENV_ID
from rmpc_env.traffic import HumanVehicle, Pedestrian, TrafficRoad, clearly_separated, prune_behind


def _env(**config):
    env = gym.make(ENV_ID, config={"duration": 600.0, **config})
    env.reset(seed=0)
    return env


def test_a_pedestrian_far_behind_the_ego_is_removed_and_still_counts_as_seen():
    env = _env()
    u = env.unwrapped
    pedestrian = u.inject_pedestrian(x=-280.0, side="min", start_time_s=0.0, walk_m=1.0, pause_s=0.5)
    ahead = u.inject_pedestrian(x=400.0, side="max", start_time_s=0.0, walk_m=0.0)
    assert pedestrian in u.road.vehicles
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert pedestrian in u.road.vehicles and info["pedestrian_visible"]
    for _ in range(60):  # 3 s: the ego is more than 300 m ahead of it
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert pedestrian not in u.road.vehicles and pedestrian not in u.pedestrians
    assert ahead in u.road.vehicles and ahead in u.pedestrians
    assert info["pedestrian_visible"]  # it was seen; being removed does not unsee it


def test_what_could_still_reach_the_ego_is_kept():
    env = _env()
    u = env.unwrapped
    road, ego = u.road, u.vehicle
    pedestrian = u.inject_pedestrian(x=-280.0, side="min", start_time_s=0.0, walk_m=1.0)
    lane = road.network.get_closest_lane_index(np.array([-295.0, 0.0]))
    car = HumanVehicle(road, road.network.get_lane(lane).position(5.0, 0.0), speed=25.0, target_speed=25.0)
    road.vehicles.append(car)
    assert prune_behind(road, ego, 15.0, behind_m=250.0) == []  # a faster car is behind the pedestrian
    car.speed = car.target_speed = 10.0
    assert set(map(id, prune_behind(road, ego, 15.0, behind_m=250.0))) == {id(pedestrian), id(car)}
    assert pedestrian not in road.vehicles and car not in road.vehicles and ego in road.vehicles


def _crowded_road(seed: int):
    """The env's road with many vehicles and pedestrians packed close, some at equal ``x``."""
    env = _env(vehicles_count=8, human_lane_changes=True)
    u = env.unwrapped
    rng = np.random.default_rng(seed)
    for k in range(40):
        u.inject_pedestrian(x=float(rng.uniform(5.0, 80.0)), side="min" if k % 2 else "max", start_time_s=0.0, walk_m=6.0)
    for k in range(6):  # ties: pedestrians at one x
        u.inject_pedestrian(x=30.0, side="min" if k % 2 else "max", start_time_s=0.0, walk_m=2.0 + k)
    for _ in range(30):
        _, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        if terminated or truncated:  # the ego ran into the crowd: the road is crowded enough
            break
    return env


def _all_pairs_collisions(road: TrafficRoad, dt: float) -> list[tuple[int, int]]:
    """highway-env's loop: every (vehicle, later road user) pair, in order; the pairs it would test."""
    users = road.vehicles + road.objects
    tested = []
    for i, vehicle in enumerate(road.vehicles):
        for other in users[i + 1 :]:
            if not (vehicle.check_collisions or other.check_collisions):
                continue
            dx, dy = other.position - vehicle.position
            reach = (vehicle.diagonal + other.diagonal) / 2.0 + vehicle.speed * dt
            if dx * dx + dy * dy > reach * reach or clearly_separated(vehicle, other, dt):
                continue
            tested.append((id(vehicle), id(other)))
    return tested


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_collision_sweep_tests_the_pairs_of_the_all_pairs_loop_in_its_order(seed, monkeypatch):
    env = _crowded_road(seed)
    road = env.unwrapped.road
    dt = env.unwrapped._frame_dt
    calls: list[tuple[int, int]] = []
    for user in road.vehicles:
        monkeypatch.setattr(user, "handle_collisions", lambda other, dt, user=user: calls.append((id(user), id(other))))
    for user in road.vehicles:
        monkeypatch.setattr(user, "step", lambda dt: None)  # nobody moves: the reference sees the same positions
    expected = _all_pairs_collisions(road, dt)
    road.step(dt)
    assert calls == expected and len(calls) > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sorted_neighbours_equal_the_linear_scan(seed):
    env = _crowded_road(seed)
    road = env.unwrapped.road
    lanes = list(road.network.lanes_dict())
    road._positions = road.road_user_positions()
    try:
        for vehicle in road.vehicles:
            for lane_index in lanes:
                fast = road.neighbour_vehicles(vehicle, lane_index)
                road._positions, saved = None, road._positions
                scanned = road.neighbour_vehicles(vehicle, lane_index)
                road._positions, road._sorted = saved, road._sorted
                assert fast == scanned, (vehicle, lane_index)
    finally:
        road._positions = road._sorted = None
    assert any(isinstance(v, Pedestrian) for v in road.vehicles)
