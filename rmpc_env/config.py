"""Configuration of :class:`rmpc_env.env.RmpcLaneChangeEnv`: defaults and validation.

highway-env style: :func:`default_config` returns a plain dict, the user's ``config={...}``
is merged into it, and :func:`validate_config` checks the result. Every error is a
``ValueError`` naming the key and the allowed values or range.
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

from rmpc_env.longitudinal import ego_speed_control
from rmpc_env.scenarios import check_scenario_overrides
from rmpc_env.sensors import delay_steps, sensor_noise
from rmpc_env.settings import CONTROL_RANGES, DEFAULT_CONTROL, in_range
from rmpc_env.spec import (
    ACTION_TYPES,
    OBSERVATION_MODES,
    REWARD_TERMS,
    ROAD_CURVATURE_MAX_1PM,
    SCENARIOS,
    STIFFNESS_MODES,
    TYRES,
)

__all__ = [
    "COMMONROAD_KEYS",
    "COMMONROAD_SCENARIO",
    "CONFIG_DOCS",
    "EPISODE_OPTIONS",
    "HIGHWAY_ENV_KEYS",
    "MAX_SCREEN_PIXELS",
    "RENAMED_KEYS",
    "RESET_OPTIONS",
    "ROAD_MU_RANGE",
    "SCALING_RANGE",
    "default_config",
    "validate_config",
    "validate_reset_options",
]

RENAMED_KEYS: dict[str, str] = {"steering_penalty": "steering_reward"}
"""Old config keys that are rejected with their new name (``steering_reward = -steering_penalty``)."""


def default_config() -> dict[str, Any]:
    """The default configuration (a fresh dict).

    Keys of highway-env's ``AbstractEnv`` that its viewer reads (``screen_width``,
    ``scaling``, ``offscreen_rendering``, ...) are kept with the same meaning. The keys of the
    controllers' settings (``info["control"]``) take their defaults from
    :data:`rmpc_env.settings.DEFAULT_CONTROL`.
    """
    control = DEFAULT_CONTROL
    return {
        # scenario and road
        "scenario": "normal",
        "scenario_params": {},  # overrides of rmpc_env.scenarios.ScenarioParams fields
        "randomize_scenario": False,  # draw scenario parameters from the seed (documented ranges)
        "road_mu": control.road_mu,
        "road_curvature": 0.0,  # 1/m, + turning left: a road of constant curvature (0: straight); not with commonroad
        # scenario "commonroad": a recorded CommonRoad scene (rmpc_env.commonroad)
        "commonroad_file": None,  # path of the CommonRoad XML file
        "commonroad_target_lane": "goal",  # goal (or the only neighbour lane) | left | right
        "commonroad_pedestrian": False,  # the unexpected scenario's hidden pedestrian on the recorded road
        # relative error of the adhesion estimate in obs["v2x"] (V2X.ROAD_MU_ESTIMATE): the estimate is
        # road_mu * (1 + e), e uniform in [-err, err] drawn once per episode from the seeded np_random
        "road_mu_estimate_error": 0.0,
        "lanes_count": control.lanes_count,
        "lane_width": control.lane_width_m,  # m
        "ego_lane": 1,
        "target_lane": 0,
        "vehicles_count": 3,  # IDM background vehicles (besides scenario actors)
        "human_lane_changes": False,  # background vehicles change lanes (MOBIL) if True
        # ego plant
        "speed": control.speed_mps,  # m/s, the ego's longitudinal speed (its start speed with ego_speed_control="idm")
        "ego_speed_control": None,  # constant | idm | None: idm on commonroad, constant otherwise (rmpc_env.longitudinal)
        "kappa": 1.2,  # plant stiffness box [C/kappa, kappa*C]
        "stiffness_mode": "episode",  # fixed | episode | time_varying
        "stiffness_factors": (1.0, 1.0),  # (Cf/C, Cr/C) in "fixed" mode, each in [1/kappa, kappa]
        "stiffness_variation_hz": (0.05, 0.3),  # frequency range of the time_varying mode (Hz)
        "tyre": "fiala",
        "steering_angle_max": control.steering_angle_max_rad,  # rad
        "steering_rate_max": control.steering_rate_max_radps,  # rad/s
        "action_type": control.action_type,  # steering_rate | steering_angle
        # s, first-order steering-angle servo (steering_angle mode), bandwidth 1/(2 pi tau) = 5.3 Hz
        "steering_servo_time_constant_s": control.steering_servo_time_constant_s,
        # timing
        "policy_frequency": round(1.0 / control.control_period_s),  # Hz, env steps per second (20)
        "simulation_frequency": 20,  # Hz, traffic frames per second (multiple of policy_frequency)
        "plant_frequency": 200,  # Hz, RK4 rate of the ego plant (multiple of simulation_frequency)
        "duration": 15.0,  # s, episode truncation
        # observation
        "observation_mode": control.observation_mode,  # physical (SI units) | normalized (ego-relative, in [-1, 1])
        "observation_objects": control.observation_objects,
        "perception_range": 150.0,  # m
        # sensors and actuator (rmpc_env.sensors): 0 = exact and immediate
        "sensor_noise": 0,  # 0 | "typical" | "2x_typical" | dict of standard deviations (rmpc_env.sensors)
        "sensor_delay_s": control.sensor_delay_s,  # s, whole control periods
        "actuator_delay_s": control.actuator_delay_s,  # s, whole control periods
        # reward: weight of each term of rmpc_env.spec.REWARD_TERMS, key "<term>_reward"
        "lane_reward": 0.6,
        "heading_reward": 0.2,
        "steering_reward": -0.2,
        "completion_reward": 1.0,
        "collision_reward": -1.0,
        "offroad_reward": -1.0,
        "lane_change_tolerance_m": 0.5,
        # rendering (highway-env viewer)
        "screen_width": 1000,
        "screen_height": 200,
        "centering_position": [0.3, 0.5],
        "scaling": 6.0,
        "show_trajectories": False,
        "render_agent": True,
        "offscreen_rendering": None,
        "real_time_rendering": False,
        "manual_control": False,
        "neighbour_vehicles_connected_lanes": False,
    }


CONFIG_DOCS: dict[str, str] = {
    "scenario": "the paper's scenario (`rmpc_env.spec.SCENARIOS`), or `commonroad`: a recorded CommonRoad scene "
    "(`commonroad_file`)",
    "scenario_params": "overrides of `rmpc_env.scenarios.ScenarioParams` fields (obstacle distance, warning time, actors)",
    "randomize_scenario": "draw the scenario parameters from their documented ranges with the seed",
    "road_curvature": "curvature of the road (1/m, `+` turning left; 0 straight): the env's frame is then the path frame "
    "of the ego lane's centre line (`rmpc_env.path`)",
    "commonroad_file": "the CommonRoad XML file of `scenario='commonroad'`; it sets `speed`, `lanes_count`, `lane_width`, "
    "`ego_lane`, `target_lane` and `duration` (`rmpc_env.commonroad`)",
    "commonroad_target_lane": "the lane change's target on a CommonRoad scene: `goal` (its goal lanelet, or the only lane "
    "next to the ego's), `left` or `right`",
    "commonroad_pedestrian": "add the `unexpected` scenario's hidden crossing pedestrian to a CommonRoad scene",
    "road_mu": "road adhesion mu: tyre peak force `mu Fz` (1.0 dry, 0.5 wet, 0.3 snow)",
    "road_mu_estimate_error": "relative error e of the adhesion estimate in `obs['v2x']`: `road_mu (1 + e)`, "
    "e uniform in [-err, err], drawn once per episode",
    "lanes_count": "number of lanes",
    "lane_width": "lane width (m)",
    "ego_lane": "the ego's start lane (0 = lowest y)",
    "target_lane": "the lane the V2X warning asks for; adjacent to `ego_lane`",
    "vehicles_count": "IDM background vehicles, besides the scenario's actors",
    "human_lane_changes": "background vehicles change lanes (MOBIL)",
    "speed": "longitudinal speed of the ego (m/s): constant, or its start speed and the IDM's desired speed with "
    "`ego_speed_control='idm'`",
    "ego_speed_control": "the ego's longitudinal speed: `constant`, or `idm` (car following on the leader in its lane, "
    "`rmpc_env.longitudinal`); None: `idm` on `scenario='commonroad'`, `constant` on the paper's scenarios",
    "kappa": "plant cornering-stiffness box `[C/kappa, kappa C]` (-)",
    "stiffness_mode": "how the plant stiffness is drawn: fixed, per episode, or varying in time",
    "stiffness_factors": "(Cf/C, Cr/C) in the `fixed` mode, each in [1/kappa, kappa]",
    "stiffness_variation_hz": "frequency range of the `time_varying` mode (Hz)",
    "tyre": "tyre model of the plant",
    "steering_angle_max": "front-wheel steering angle limit (rad)",
    "steering_rate_max": "front-wheel steering rate limit (rad/s)",
    "action_type": "what the action commands: steering rate or steering angle",
    "steering_servo_time_constant_s": "time constant of the first-order steering-angle servo (`steering_angle` mode, s)",
    "policy_frequency": "env steps per second (Hz); the control period is its inverse",
    "simulation_frequency": "traffic frames per second (Hz), a multiple of `policy_frequency`",
    "plant_frequency": "RK4 rate of the ego plant (Hz), a multiple of `simulation_frequency`",
    "duration": "episode truncation (s)",
    "observation_mode": "SI units (`physical`) or ego-relative values in [-1, 1] (`normalized`, for RL)",
    "observation_objects": "rows of `obs['objects']`: the nearest road users, then zero rows",
    "perception_range": "largest centre distance of an observed road user (m)",
    "sensor_noise": "measurement noise of the observation: 0, `typical`, `2x_typical` or a dict of standard deviations "
    "(`rmpc_env.sensors`)",
    "sensor_delay_s": "latency of the observation (s), a whole number of control periods",
    "actuator_delay_s": "dead time of the steering command (s), a whole number of control periods",
    "lane_reward": "weight of the `lane` reward term",
    "heading_reward": "weight of the `heading` reward term",
    "steering_reward": "weight of the `steering` reward term (a penalty: <= 0)",
    "completion_reward": "weight of the `completion` reward term",
    "collision_reward": "weight of the `collision` reward term (a penalty: <= 0)",
    "offroad_reward": "weight of the `offroad` reward term (a penalty: <= 0)",
    "lane_change_tolerance_m": "largest |y - y_target| of a completed lane change (m)",
    "screen_width": "viewer width (pixels), highway-env",
    "screen_height": "viewer height (pixels), highway-env",
    "centering_position": "ego position on the screen (fractions of width and height), highway-env",
    "scaling": "viewer scale (pixels per m), highway-env",
    "show_trajectories": "draw the vehicles' past positions, highway-env",
    "render_agent": "render the ego, highway-env",
    "offscreen_rendering": "render without a window (None: offscreen unless `render_mode='human'`)",
    "real_time_rendering": "slow the viewer down to real time, highway-env",
    "manual_control": "steer the ego from the keyboard, highway-env",
    "neighbour_vehicles_connected_lanes": "road users in connected lanes count as neighbours (highway-env's road option)",
}
"""One line per key of :func:`default_config`: what it means, with its unit (the documentation's
config table is generated from it, the defaults and the ranges :func:`validate_config` enforces)."""


def _number(
    config: dict, key: str, lo: float, hi: float, lo_open: bool = False, hi_open: bool = False, where: str = "config"
) -> float:
    value = config[key]
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)):
        raise ValueError(f"{where}[{key!r}] must be a finite number, got {value!r}")
    value = float(value)
    if not in_range(value, lo, hi, lo_open, hi_open):
        interval = f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
        raise ValueError(f"{where}[{key!r}] must be in {interval}, got {value!r}")
    return value


ROAD_MU_RANGE: tuple[float, float] = (CONTROL_RANGES["road_mu"][0], CONTROL_RANGES["road_mu"][1])
"""Accepted ``road_mu`` (-, :data:`rmpc_env.settings.CONTROL_RANGES`): from below ice (the paper sweeps dry 1.0 to
snow 0.3) to the plant's upper bound; below it the tyre's peak force ``mu * Fz`` is too small for the plant's
sliding-slip arithmetic."""

SCALING_RANGE: tuple[float, float] = (0.1, 1000.0)
"""Accepted render ``scaling`` (pixels per m): highway-env draws lane stripes over the visible road, whose
length grows as ``1 / scaling`` (10 km across a 1000-pixel screen at the lower bound)."""

MAX_SCREEN_PIXELS: int = 8192 * 4096
"""Largest ``screen_width * screen_height``: one RGB frame of ~100 MB."""


def _integer(config: dict, key: str, lo: int, hi: int, where: str = "config") -> int:
    value = config[key]
    if isinstance(value, bool) or not isinstance(value, Integral):
        if isinstance(value, Real) and float(value).is_integer():
            value = int(float(value))
        else:
            raise ValueError(f"{where}[{key!r}] must be an integer in [{lo}, {hi}], got {value!r}")
    value = int(value)
    if not lo <= value <= hi:
        raise ValueError(f"{where}[{key!r}] must be an integer in [{lo}, {hi}], got {value!r}")
    return value


def _setting(config: dict, key: str, setting: str, where: str = "config") -> Any:
    """``config[key]`` checked against the range of the controllers' setting ``setting``
    (:data:`rmpc_env.settings.CONTROL_RANGES`, the one definition of those ranges); ``where``
    names the dict in the message."""
    lo, hi, lo_open = CONTROL_RANGES[setting]
    if isinstance(lo, int) and isinstance(hi, int):
        return _integer(config, key, lo, hi, where=where)
    return _number(config, key, lo, hi, lo_open=lo_open, where=where)


def _choice(config: dict, key: str, allowed: tuple, where: str = "config") -> str:
    value = config[key]
    if value not in allowed:
        raise ValueError(f"{where}[{key!r}] must be one of {allowed}, got {value!r}")
    return value


def _boolean(config: dict, key: str) -> bool:
    value = config[key]
    if not isinstance(value, bool):
        raise ValueError(f"config[{key!r}] must be True or False, got {value!r}")
    return value


def _pair(config: dict, key: str, lo: float, hi: float) -> tuple[float, float]:
    value = config[key]
    if isinstance(value, (str, bytes)) or any(isinstance(v, (bool, str, bytes)) for v in _items(value)):
        raise ValueError(f"config[{key!r}] must be a pair of numbers in [{lo:.6g}, {hi:.6g}], got {value!r}")
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"config[{key!r}] must be a pair of numbers in [{lo}, {hi}], got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and lo <= a <= hi and lo <= b <= hi):
        raise ValueError(f"config[{key!r}] must be a pair of numbers in [{lo:.6g}, {hi:.6g}], got {value!r}")
    return a, b


def _items(value: Any) -> list:
    try:
        return list(value)
    except TypeError:
        return []


COMMONROAD_SCENARIO = "commonroad"
"""The ``scenario`` of a recorded CommonRoad scene (``commonroad_file``)."""

COMMONROAD_KEYS: tuple[str, ...] = ("speed", "lanes_count", "lane_width", "ego_lane", "target_lane", "duration")
"""The keys a CommonRoad file sets (:func:`validate_config`); giving one with ``scenario='commonroad'`` raises."""


def _check_commonroad(config: dict[str, Any]) -> None:
    """The ``commonroad_*`` keys; with ``scenario='commonroad'`` the file's keys (:func:`_from_commonroad_file`)."""
    _boolean(config, "commonroad_pedestrian")
    _choice(config, "commonroad_target_lane", ("goal", "left", "right"))
    if config["scenario"] == COMMONROAD_SCENARIO:
        _from_commonroad_file(config)
    elif config["commonroad_file"] is not None:
        raise ValueError(
            f"config['commonroad_file'] must be the path of a CommonRoad XML file with scenario={COMMONROAD_SCENARIO!r}, "
            f"got {config['commonroad_file']!r} with scenario={config['scenario']!r}"
        )
    elif config["commonroad_pedestrian"]:
        raise ValueError(
            f"config['commonroad_pedestrian'] needs scenario={COMMONROAD_SCENARIO!r}, got scenario={config['scenario']!r}"
        )


def _check_curved_road(config: dict[str, Any]) -> None:
    """``road_curvature``: in range, 0 on a CommonRoad scene; a curved road needs the physical observation."""
    config["road_curvature"] = _number(config, "road_curvature", -ROAD_CURVATURE_MAX_1PM, ROAD_CURVATURE_MAX_1PM)
    curved = config["road_curvature"] != 0.0 or config["scenario"] == COMMONROAD_SCENARIO
    if config["road_curvature"] != 0.0 and config["scenario"] == COMMONROAD_SCENARIO:
        raise ValueError("config['road_curvature'] must be 0 with scenario='commonroad' (the file's lanes give the curvature)")
    if curved and config["observation_mode"] == "normalized":
        raise ValueError(
            "config['observation_mode']='normalized' is for the straight road; a curved road "
            "(road_curvature != 0 or scenario='commonroad') needs observation_mode='physical'"
        )


def _from_commonroad_file(config: dict[str, Any]) -> None:
    """Set :data:`COMMONROAD_KEYS` from ``config['commonroad_file']`` (:func:`rmpc_env.commonroad.load_scene`)."""
    from rmpc_env.commonroad import load_scene

    path = config["commonroad_file"]
    if not isinstance(path, str) or not path:
        raise ValueError(
            f"config['commonroad_file'] must be the path of a CommonRoad XML file with scenario='commonroad', got {path!r}"
        )
    scene = load_scene(path, config["commonroad_target_lane"])
    config.update(
        speed=scene.ego_speed_mps,
        lanes_count=scene.lanes_count,
        lane_width=scene.lane_width_m,
        ego_lane=scene.ego_lane,
        target_lane=scene.target_lane,
        duration=scene.duration_s,
    )


def _sensors(config: dict) -> None:
    """Check the sensor keys (:mod:`rmpc_env.sensors`): the noise value, the delays in whole control periods."""
    sensor_noise(config["sensor_noise"])
    if isinstance(config["sensor_noise"], dict):
        config["sensor_noise"] = dict(config["sensor_noise"])  # the caller's dict is kept
    period_s = 1.0 / config["policy_frequency"]
    for key in ("sensor_delay_s", "actuator_delay_s"):
        delay_steps(config[key], period_s, key)
        config[key] = float(config[key])


HIGHWAY_ENV_KEYS: dict[str, tuple[str, tuple[str, ...]]] = {
    "action": ("action_type", ACTION_TYPES),
    "observation": ("observation_mode", OBSERVATION_MODES),
}
"""highway-env's config keys that this env replaces: ``{key: (this env's key, its allowed values)}``."""


def _highway_env_key(key: str, value: Any) -> str:
    """The error message for highway-env's ``config[key]`` (a key of :data:`HIGHWAY_ENV_KEYS`)."""
    equivalent, values = HIGHWAY_ENV_KEYS[key]
    what = {
        "action": "the action is always Box(-1, 1, (1,), float32), and what it commands is",
        "observation": "the observation is this env's Dict of boxes, and which one is",
    }[key]
    alias = " (config['action'] = one of them, or {'type': one of them}, is an alias of it)" if key == "action" else ""
    return (
        f"config[{key!r}] = {value!r} is highway-env's {key} configuration, which RmpcLaneChange-v0 does not take: "
        f"{what} config[{equivalent!r}], one of {values}{alias}"
    )


def _replace_highway_env_keys(config: dict[str, Any]) -> None:
    """Refuse highway-env's ``observation`` key, and its ``action`` key unless it is the alias of
    ``action_type`` (replaced by it in ``config``)."""
    if "observation" in config:
        raise ValueError(_highway_env_key("observation", config["observation"]))
    if "action" in config:
        action = config["action"]
        action_type = action.get("type") if isinstance(action, dict) and set(action) == {"type"} else action
        if not isinstance(action_type, str) or action_type not in ACTION_TYPES:
            raise ValueError(_highway_env_key("action", action))
        del config["action"]
        config["action_type"] = action_type


EPISODE_OPTIONS: tuple[str, ...] = ("scenario", "road_mu", "scenario_params")
"""Keys of ``reset(options=...)`` that set one episode (:func:`validate_reset_options`)."""

RESET_OPTIONS: tuple[str, ...] = ("config", *EPISODE_OPTIONS)
"""Every key ``reset(options=...)`` takes: ``config`` reconfigures the env, the others set one episode."""


def validate_reset_options(options: Any) -> dict[str, Any]:
    """Check the options of ``reset(options=...)`` and return the episode's overrides (normalized).

    ``scenario``, ``road_mu`` and ``scenario_params`` (:data:`EPISODE_OPTIONS`) replace the
    configured value of that config key for the one episode the reset starts, with the values
    :func:`validate_config` allows; ``config`` is checked by the env (it reconfigures).

    :param options: ``None`` or a dict with keys of :data:`RESET_OPTIONS`
    :return: ``{key: value}`` of the episode options given (``scenario_params`` a fresh dict)
    :raises ValueError: not a dict, an unknown key (listing the allowed ones), or a value outside what
        the config key allows (naming ``options[key]``)
    """
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"reset options must be a dict with keys in {list(RESET_OPTIONS)}, got {type(options).__name__}")
    unknown = sorted(set(options) - set(RESET_OPTIONS), key=str)
    if unknown:
        raise ValueError(
            f"unknown reset option(s) {unknown}; allowed: {list(RESET_OPTIONS)} ('config' reconfigures the env, "
            f"{', '.join(repr(k) for k in EPISODE_OPTIONS)} set one episode)"
        )
    where = "reset options"
    episode: dict[str, Any] = {}
    if "scenario" in options:
        episode["scenario"] = _choice(options, "scenario", SCENARIOS, where=where)
    if "road_mu" in options:
        episode["road_mu"] = _setting(options, "road_mu", "road_mu", where=where)
    if "scenario_params" in options:
        overrides = options["scenario_params"]
        if not isinstance(overrides, dict):
            raise ValueError(f"{where}['scenario_params'] must be a dict, got {overrides!r}")
        overrides = dict(overrides)  # normalized below, the caller's dict is kept
        try:
            check_scenario_overrides(overrides)
        except ValueError as error:
            raise ValueError(f"{where}['scenario_params']: {error}") from None
        episode["scenario_params"] = overrides
    return episode


def validate_config(config: dict[str, Any]) -> dict[str, Any]:
    """Check a merged configuration and normalize its values (in place and returned).

    ``config["action"]`` (one of :data:`rmpc_env.spec.ACTION_TYPES`, or highway-env's form
    ``{"type": ...}`` of it) is accepted as an alias of ``action_type``. highway-env's own
    ``action`` and ``observation`` configurations (``{"type": "ContinuousAction"}``, ...) are
    refused naming the key passed and this env's equivalent (:data:`HIGHWAY_ENV_KEYS`).

    :raises ValueError: on an unknown key or a value out of its allowed range
    """
    allowed = default_config()
    _replace_highway_env_keys(config)
    for old, new in RENAMED_KEYS.items():
        if old in config:
            raise ValueError(
                f"config key {old!r} was renamed {new!r} (a weight of the reward's weighted sum, "
                f"negative for a penalty: {new} = -{old}, default {allowed[new]})"
            )
    unknown = sorted(set(config) - set(allowed))
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown}; allowed keys: {sorted(allowed)}")

    _choice(config, "scenario", (*SCENARIOS, COMMONROAD_SCENARIO))
    _check_commonroad(config)
    if not isinstance(config["scenario_params"], dict):
        raise ValueError(f"config['scenario_params'] must be a dict, got {config['scenario_params']!r}")
    config["scenario_params"] = dict(config["scenario_params"])  # normalized below, the caller's dict is kept
    check_scenario_overrides(config["scenario_params"])
    _boolean(config, "randomize_scenario")
    config["road_mu"] = _setting(config, "road_mu", "road_mu")
    config["road_mu_estimate_error"] = _number(config, "road_mu_estimate_error", 0.0, 0.5)
    config["lanes_count"] = _setting(config, "lanes_count", "lanes_count")
    config["lane_width"] = _setting(config, "lane_width", "lane_width_m")
    config["ego_lane"] = _integer(config, "ego_lane", 0, config["lanes_count"] - 1)
    config["target_lane"] = _integer(config, "target_lane", 0, config["lanes_count"] - 1)
    if abs(config["target_lane"] - config["ego_lane"]) != 1:
        raise ValueError(
            f"config['target_lane'] must be adjacent to ego_lane={config['ego_lane']} "
            f"(one of {[i for i in (config['ego_lane'] - 1, config['ego_lane'] + 1) if 0 <= i < config['lanes_count']]}), "
            f"got {config['target_lane']!r}"
        )
    config["vehicles_count"] = _integer(config, "vehicles_count", 0, 30)
    _boolean(config, "human_lane_changes")

    config["speed"] = _setting(config, "speed", "speed_mps")
    ego_speed_control(config["ego_speed_control"], config["scenario"])  # None (the scenario's) or a valid name
    config["kappa"] = _number(config, "kappa", 1.0, 3.0)
    _choice(config, "stiffness_mode", STIFFNESS_MODES)
    config["stiffness_factors"] = _pair(config, "stiffness_factors", 1.0 / config["kappa"] - 1e-12, config["kappa"] + 1e-12)
    config["stiffness_variation_hz"] = _pair(config, "stiffness_variation_hz", 0.0, 5.0)
    if config["stiffness_variation_hz"][0] > config["stiffness_variation_hz"][1]:
        raise ValueError(
            f"config['stiffness_variation_hz'] must be (low, high) with low <= high, got {config['stiffness_variation_hz']!r}"
        )
    _choice(config, "tyre", TYRES)
    config["steering_angle_max"] = _setting(config, "steering_angle_max", "steering_angle_max_rad")
    config["steering_rate_max"] = _setting(config, "steering_rate_max", "steering_rate_max_radps")
    _choice(config, "action_type", ACTION_TYPES)
    servo = "steering_servo_time_constant_s"
    config[servo] = _setting(config, servo, servo)

    config["policy_frequency"] = _integer(config, "policy_frequency", 1, 1000)
    config["simulation_frequency"] = _integer(config, "simulation_frequency", 1, 1000)
    config["plant_frequency"] = _integer(config, "plant_frequency", 100, 10000)
    if config["simulation_frequency"] % config["policy_frequency"]:
        raise ValueError(
            f"config['simulation_frequency'] must be a positive multiple of policy_frequency={config['policy_frequency']}, "
            f"got {config['simulation_frequency']!r}"
        )
    if config["plant_frequency"] % config["simulation_frequency"]:
        raise ValueError(
            f"config['plant_frequency'] must be a multiple of simulation_frequency={config['simulation_frequency']} "
            f"and >= 100 Hz, got {config['plant_frequency']!r}"
        )
    config["duration"] = _number(config, "duration", 0.0, 600.0, lo_open=True)

    _choice(config, "observation_mode", OBSERVATION_MODES)
    _check_curved_road(config)
    config["observation_objects"] = _setting(config, "observation_objects", "observation_objects")
    config["perception_range"] = _number(config, "perception_range", 0.0, 1000.0, lo_open=True)
    _sensors(config)

    for term in REWARD_TERMS:  # bonuses >= 0, penalties <= 0
        key = f"{term}_reward"
        lo, hi = (-10.0, 0.0) if term in ("steering", "collision", "offroad") else (0.0, 10.0)
        config[key] = _number(config, key, lo, hi)
    config["lane_change_tolerance_m"] = _number(config, "lane_change_tolerance_m", 0.0, 2.0, lo_open=True)

    # highway-env viewer
    config["screen_width"] = _integer(config, "screen_width", 16, 8192)
    config["screen_height"] = _integer(config, "screen_height", 16, 8192)
    if config["screen_width"] * config["screen_height"] > MAX_SCREEN_PIXELS:
        raise ValueError(
            f"config['screen_width'] * config['screen_height'] must be at most {MAX_SCREEN_PIXELS} pixels "
            f"(an RGB frame of ~100 MB, e.g. 8192 x 4096), got {config['screen_width']} x {config['screen_height']}"
        )
    config["scaling"] = _number(config, "scaling", *SCALING_RANGE)  # pixels per m
    config["centering_position"] = list(_pair(config, "centering_position", 0.0, 1.0))  # fraction of the screen
    for key in ("show_trajectories", "render_agent", "real_time_rendering", "manual_control"):
        _boolean(config, key)
    _boolean(config, "neighbour_vehicles_connected_lanes")
    if config["offscreen_rendering"] is not None:
        _boolean(config, "offscreen_rendering")
    return config
