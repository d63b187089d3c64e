"""CommonRoad scenes in the env: the two shipped recordings (tests/data/commonroad, BSD-3 licence beside them)."""

import json
import math
import shutil
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import controllers
import rmpc_env  # noqa: F401  (registers the env)
from rmpc_env._optional import MissingExtraError
from rmpc_env.spec import ROAD_CURVATURE_KEY, Ego

DATA = Path(__file__).parent / "data" / "commonroad"
A9 = DATA / "DEU_A9-3_1_T-1.xml"
US101 = DATA / "USA_US101-3_3_T-1.xml"

reader = pytest.importorskip(
    "commonroad.common.reader.file_reader_xml", reason="the CommonRoad scenes need the 'commonroad' extra (commonroad-io)"
)

from rmpc_env.commonroad import LANE_CENTRE_TOLERANCE_M, load_scene  # noqa: E402
from rmpc_env.replay import ReplayedVehicle  # noqa: E402


def _env(path: Path, **config):
    return gym.make("RmpcLaneChange-v0", config={"scenario": "commonroad", "commonroad_file": str(path), **config})


def test_the_test_data_carries_its_licence():
    assert "BSD" in (DATA / "LICENSE.txt").read_text() or "Redistribution" in (DATA / "LICENSE.txt").read_text()


@pytest.mark.parametrize(
    ("path", "lanes", "ego_lane", "speed", "tracks", "goal"),
    [(A9, 3, 2, 28.2656, 9, (0.0, 6.0)), (US101, 6, 5, 9.65, 12, (3.0, 3.1))],
)
def test_both_files_load_as_scenes(path, lanes, ego_lane, speed, tracks, goal):
    scene = load_scene(path)
    assert (scene.lanes_count, scene.ego_lane, scene.ego_speed_mps) == (lanes, ego_lane, speed)
    assert scene.target_lane == ego_lane - 1  # the ego is in the leftmost lane: the only neighbour is right of it
    assert 3.3 < scene.lane_width_m < 3.6
    assert scene.lane_centre_error_m <= LANE_CENTRE_TOLERANCE_M
    assert len(scene.tracks) == tracks and (scene.goal.t_start_s, scene.goal.t_end_s) == pytest.approx(goal)
    # the ego starts on its lane (within half a lane of the centre), the recordings start at t = 0 and last the
    # file's horizon at most, each road user has the size of its rectangle in the file
    assert abs(scene.ego_y_m - ego_lane * scene.lane_width_m) < 0.5 * scene.lane_width_m
    for track in scene.tracks:
        assert track.t[0] == 0.0 and np.all(np.diff(track.t) > 0) and track.t[-1] <= goal[1] + 1e-9
        assert 3.0 <= track.length <= 11.0 and 1.4 <= track.width <= 2.8
    # the reference line: a gently curved motorway, and the file's vertices within a quarter metre of it
    assert 0.0 < scene.path.max_abs_curvature() < 1 / 1000 and scene.path.fit_error_m < 0.25


def test_the_us101_goal_is_its_lanelet_in_world_coordinates():
    scene = load_scene(US101)
    assert scene.goal.description == "lanelet 31, speed 0-8.6007 m/s"
    x, y, _ = scene.path.to_world(20.0, 0.0, 0.0)  # the ego's lane centre, 20 m ahead
    assert scene.goal.contains(3.05, (x, y), 5.0)
    assert not scene.goal.contains(3.05, (x, y), 9.65)  # the recorded start speed is above the goal's velocity
    assert not scene.goal.contains(1.0, (x, y), 5.0)  # outside the goal's time interval
    with pytest.raises(ValueError, match="velocity interval"):
        scene.goal.contains(3.05, (x, y))
    x, y, _ = scene.path.to_world(20.0, -scene.lane_width_m, 0.0)  # the lane to the right
    assert not scene.goal.contains(3.05, (x, y), 5.0)


@pytest.mark.parametrize("path", [A9, US101])
def test_an_episode_runs_with_the_file_settings_and_replays_the_recording(path):
    scene = load_scene(path)
    env = _env(path)
    obs, info = env.reset(seed=0)
    cfg = env.unwrapped.config
    assert (cfg["speed"], cfg["lanes_count"], cfg["ego_lane"], cfg["target_lane"], cfg["duration"]) == (
        scene.ego_speed_mps,
        scene.lanes_count,
        scene.ego_lane,
        scene.target_lane,
        scene.duration_s,
    )
    assert info["control"].speed_mps == scene.ego_speed_mps
    assert obs["ego"][Ego.Y] == pytest.approx(scene.ego_y_m, abs=1e-5)
    assert obs["ego"][Ego.PSI] == pytest.approx(scene.ego_psi_rad, abs=1e-6)
    assert obs[ROAD_CURVATURE_KEY][0] == pytest.approx(scene.path.curvature(0.0), abs=1e-8)
    replayed = [v for v in env.unwrapped.road.vehicles if isinstance(v, ReplayedVehicle)]
    assert len(replayed) == len(scene.tracks)
    steps = 0
    terminated = truncated = False
    while not (terminated or truncated):
        obs, _r, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        steps += 1
        t = info["time_s"]
        for vehicle in replayed:  # while its recording lasts, a vehicle is where the recording puts it
            track = vehicle.track
            if vehicle.replaying:
                assert vehicle.position[0] == pytest.approx(np.interp(t, track.t, track.x), abs=1e-9)
                assert vehicle.position[1] == pytest.approx(np.interp(t, track.t, track.y), abs=1e-9)
    assert "goal_reached" in info and info["min_distance_m"] >= 0.0
    if path == US101:
        # the recorded congestion brakes ahead of the ego: the IDM ego (the scene's default) brakes behind it and,
        # steered straight, reaches the goal (its lanelet, below the goal's speed)
        assert truncated and info["goal_reached"] and info["is_success"] and info["ego_speed_mps"] < 8.6
        # at a constant 9.65 m/s it runs into the recorded car, a road user as solid as any other
        env = _env(path, ego_speed_control="constant")
        env.reset(seed=0)
        terminated = truncated = False
        while not (terminated or truncated):
            _obs, _r, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        assert terminated and info["crashed"] and info["min_distance_m"] == 0.0 and not info["is_success"]
    else:
        # A9: the goal is the time interval alone; zero steering keeps the ego on the road to its end
        assert truncated and steps == round(scene.duration_s * 20) and info["goal_reached"] and info["is_success"]


def test_a_recording_that_ends_goes_on_under_idm_in_its_lane():
    """A recording that ends in one of the env's lanes goes on as an IDM driver of that lane (its last recorded
    speed its desired one); A9's vehicle 3605, recorded for 0.2 s on the rightmost lane the env leaves out (an
    exit), goes straight on at its last speed and heading."""
    from rmpc_env.commonroad import Track

    env = _env(A9)
    env.reset(seed=0)
    road = env.unwrapped.road
    w = env.unwrapped.config["lane_width"]
    t = np.array([0.0, 0.5, 1.0])  # 1 s in lane 0, drifting towards its centre, at 20 m/s
    track = Track(1, 4.5, 1.8, t, 60.0 + 20.0 * t, np.array([0.6, 0.5, 0.4]), np.zeros(3), np.full(3, 20.0))
    idm = ReplayedVehicle(road, track)
    road.vehicles.append(idm)
    coasting = next(v for v in road.vehicles if isinstance(v, ReplayedVehicle) and v.track.obstacle_id == 3605)
    for _ in range(3 * 20):  # 3 s
        env.step(np.zeros(1, np.float32))
    assert not idm.replaying and not coasting.replaying
    assert idm.target_lane_index[2] == 0 and abs(idm.position[1]) < 0.1 < w  # IDM steered it to its lane's centre
    assert idm.target_speed == 20.0 and idm.position[0] > 60.0 + 20.0 * 2.5
    after = 3.0 - coasting.track.t[-1]
    x_end, y_end, heading, speed = (
        float(a[-1]) for a in (coasting.track.x, coasting.track.y, coasting.track.psi, coasting.track.speed)
    )
    assert coasting.position[0] == pytest.approx(x_end + speed * after * math.cos(heading))
    assert coasting.position[1] == pytest.approx(y_end + speed * after * math.sin(heading))


def test_the_offline_policy_drives_the_a9_scene_without_collision():
    env = _env(A9, road_mu=0.5)
    obs, info = env.reset(seed=0)
    policy = controllers.make("offline")
    policy.reset(obs, info)
    assert policy.tracker.design.speed_cell_mps == (27.5, 28.75)
    clearance = math.inf
    while True:
        obs, _r, terminated, truncated, info = env.step(policy.act(obs))
        clearance = min(clearance, info["min_distance_m"])
        if terminated or truncated:
            break
    assert truncated and info["is_success"] and not info["crashed"]
    assert clearance > 1.0


def test_the_pedestrian_of_unexpected_on_a_recorded_scene():
    env = _env(A9, commonroad_pedestrian=True)
    env.reset(seed=0)
    base = env.unwrapped
    assert len(base.pedestrians) == 1
    pedestrian = base.pedestrians[0]
    sp = base.scenario
    assert pedestrian.start_time_s == pytest.approx(sp.warning_time_s + sp.pedestrian_delay_after_warning_s)
    assert pedestrian.x == pytest.approx(base.config["speed"] * (sp.pedestrian_emerges_s + sp.pedestrian_time_to_ego_s))
    assert pedestrian.y0 < base.road_edges[0]  # the target lane is right of the ego: the pedestrian comes from that edge
    _obs, _r, _te, _tr, info = env.step(np.zeros(1, np.float32))
    assert info["v2x_warning"] is False and not info["pedestrian_visible"]


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"commonroad_file": None}, r"config\['commonroad_file'\] must be the path of a CommonRoad XML file"),
        ({"commonroad_file": "/nonexistent.xml"}, "must be an existing CommonRoad XML file"),
        ({"commonroad_file": str(A9), "speed": 15.0}, r"\['speed'\] are set by the CommonRoad file"),
        ({"commonroad_file": str(A9), "road_curvature": 0.001}, "must be 0 with scenario='commonroad'"),
        ({"commonroad_file": str(A9), "observation_mode": "normalized"}, "needs observation_mode='physical'"),
        ({"commonroad_file": str(A9), "commonroad_target_lane": "left"}, "has no lane on its left"),
        ({"commonroad_file": str(A9), "commonroad_target_lane": "up"}, "commonroad_target_lane"),
    ],
)
def test_commonroad_refusals(config, match):
    with pytest.raises(ValueError, match=match):
        gym.make("RmpcLaneChange-v0", config={"scenario": "commonroad", **config})


def test_a_reset_option_cannot_swap_a_recorded_scene_for_one_episode():
    env = _env(A9)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"reset options\['scenario'\] cannot replace scenario='commonroad'"):
        env.reset(seed=0, options={"scenario": "normal"})
    _obs, info = env.reset(seed=0, options={"road_mu": 0.5})  # an episode option that the scene keeps
    assert info["road_mu"] == 0.5 and info["scenario"] == "commonroad"


def test_commonroad_keys_need_the_commonroad_scenario():
    with pytest.raises(
        ValueError, match=r"commonroad_file'\] must be the path of a CommonRoad XML file with scenario='commonroad'"
    ):
        gym.make("RmpcLaneChange-v0", config={"commonroad_file": str(A9)})
    with pytest.raises(ValueError, match=r"commonroad_pedestrian'\] needs scenario='commonroad'"):
        gym.make("RmpcLaneChange-v0", config={"commonroad_pedestrian": True})


def test_a_speed_outside_the_schedule_is_refused_naming_it(tmp_path):
    """A recorded ego below the controllers' 2.5-35 m/s: the env runs it, the policy refuses naming the speed."""
    text = US101.read_text().replace("<exact>9.6500</exact>", "<exact>2.0000</exact>", 1)
    slow = tmp_path / "slow.xml"
    slow.write_text(text)
    env = _env(slow)
    obs, info = env.reset(seed=0)
    assert env.unwrapped.config["speed"] == 2.0
    with pytest.raises(ValueError, match=r"speed=2 m/s is outside the range 'offline' is validated for: 2.5-35 m/s"):
        controllers.make("offline").reset(obs, info)


def test_a_braking_ego_below_the_schedule_is_refused_naming_its_speed():
    """The IDM ego brakes below the lowest speed cell: the policy's next act refuses, naming the speed."""
    policy = controllers.make("offline")
    obs, info = _env(US101).reset(seed=0)
    policy.reset(obs, info)
    obs["ego"][Ego.VX] = 2.4
    with pytest.raises(ValueError, match=r"the ego's speed 2.4 m/s left the range 'offline' is validated for: 2.5-35 m/s"):
        policy.act(obs)


@pytest.mark.parametrize("name", ["offline", "online"])
def test_the_us101_scene_is_completed_by_braking_behind_the_recorded_leader(name):
    """NGSIM congestion: the leader brakes from 9.3 to 2.7 m/s; the IDM ego follows it in its lane and reaches the
    goal (its lanelet at t = 3.0-3.1 s below 8.6 m/s) without a collision, the tracker re-scheduled on its speed."""
    env = _env(US101, road_mu=1.0)
    obs, info = env.reset(seed=3000)
    assert env.unwrapped.ego_speed_control == "idm"
    policy = controllers.make(name)
    policy.reset(obs, info)
    policy.prepare_speeds(0.0, 9.65)
    speeds, errors, done = [], [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        done = terminated or truncated
        speeds.append(float(obs["ego"][Ego.VX]))
        errors.append(abs(float(policy.diagnostics["xi"][0])))
    assert info["goal_reached"] and info["is_success"] and not info["crashed"]
    assert 2.5 < min(speeds) < 4.0 and speeds[-1] < 8.6
    assert max(errors) < 0.3


def test_without_commonroad_io_the_error_names_the_extra(monkeypatch, tmp_path):
    copy = tmp_path / "a9.xml"  # a path not read before (the scenes are cached per file)
    shutil.copy(A9, copy)
    monkeypatch.setitem(sys.modules, "commonroad.common.reader.file_reader_xml", None)
    hint = r"\[commonroad\]'? and then pip install --no-deps 'commonroad-io==2026.1'"
    with pytest.raises(MissingExtraError, match=hint) as caught:
        load_scene(copy)
    assert caught.value.extra == "commonroad"


def test_the_benchmark_runs_a_scenario_file(tmp_path):
    from benchmarks.cli import main

    out = tmp_path / "run"
    code = main(
        [
            "run",
            "--scenario-file",
            str(A9),
            "--controllers",
            "lqr",
            "--mu",
            "1.0",
            "--seeds",
            "0",
            "--out",
            str(out),
            "--workers",
            "1",
            "--no-progress",
        ]
    )
    assert code == 0
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(records) == 1
    record = records[0]
    assert record["scenario"] == "commonroad-DEU_A9-3_1_T-1" and record["scenario_file"] == str(A9)
    assert record["status"] == "ok" and record["metrics"]["goal_reached"] and record["metrics"]["success"]
    assert record["metrics"]["min_distance_m"] > 1.0
    assert json.loads((out / "run.json").read_text())["scenario_files"] == {"commonroad-DEU_A9-3_1_T-1": str(A9)}


def test_the_benchmark_refuses_a_bad_scenario_file(tmp_path, capsys):
    from benchmarks.cli import main

    bad = tmp_path / "bad.xml"
    bad.write_text("<commonRoad></commonRoad>")
    code = main(["run", "--scenario-file", str(bad), "--controllers", "lqr", "--out", str(tmp_path / "run"), "--no-progress"])
    assert code == 2
    assert f"--scenario-file {bad}" in capsys.readouterr().err


def test_leaving_the_commonroad_scenario_returns_the_file_settings_to_the_defaults():
    """``configure`` to another scenario drops what the file set (speed, lanes, duration, ...), except the keys
    the caller gives."""
    from rmpc_env.config import COMMONROAD_KEYS, default_config

    env = gym.make("RmpcLaneChange-v0", config={"scenario": "commonroad", "commonroad_file": str(A9)})
    base = env.unwrapped
    assert base.config["speed"] != default_config()["speed"]  # the file's
    base.configure({"scenario": "normal", "commonroad_file": None, "duration": 3.0})
    defaults = default_config()
    assert {key: base.config[key] for key in COMMONROAD_KEYS} == {
        **{key: defaults[key] for key in COMMONROAD_KEYS},
        "duration": 3.0,
    }
    env.close()
