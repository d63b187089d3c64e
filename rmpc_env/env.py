"""``RmpcLaneChange-v0``: emergency lane change on a slippery road, on highway-env traffic."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv

from rmpc_env.config import default_config as _default_config
from rmpc_env.config import validate_config
from rmpc_env.limits import SteeringLimits
from rmpc_env.model import VehicleParams
from rmpc_env.plant import SingleTrackPlant
from rmpc_env.scenarios import ScenarioParams, scenario_params
from rmpc_env.traffic import (
    EgoVehicle,
    HumanMobilVehicle,
    HumanVehicle,
    Pedestrian,
    StaticObstacle,
    StraightRoadNetwork,
    TrafficRoad,
    kind_of,
    make_slow_vehicle,
)

__all__ = ["EGO_FEATURES", "OBJECT_FEATURES", "V2X_FEATURES", "RmpcLaneChangeEnv"]

EGO_FEATURES = ("x", "y", "psi", "vy", "r", "delta", "vx")
OBJECT_FEATURES = ("present", "dx", "dy", "vx", "vy", "length", "width", "kind")
V2X_FEATURES = ("warning", "target_lane_y", "time_since_warning")

_POSITION_X_MAX = 1.0e5  # m
_POSITION_Y_MAX = 100.0  # m
_SPEED_MAX = 60.0  # m/s
_YAW_RATE_MAX = 10.0  # rad/s
_TIME_MAX = 1000.0  # s
_ROAD_BEHIND_M = 300.0  # lanes start this far behind the ego start


class _EnvObservation:
    """Adapter so highway-env's ``AbstractEnv.reset`` / viewer find ``observation_type.observe()``."""

    def __init__(self, env: RmpcLaneChangeEnv) -> None:
        self.env = env

    def observe(self) -> dict[str, np.ndarray]:
        return self.env._observe()


class RmpcLaneChangeEnv(AbstractEnv):
    """
    ## Description

    An emergency lane change on a straight highway (highway-env road and IDM traffic).
    The ego vehicle drives at constant speed (default 15 m/s, no braking) and is steered
    only. It is a nonlinear dynamic single-track vehicle with Fiala tyres (peak force
    ``road_mu * Fz``), cornering stiffness drawn in ``[C/kappa, kappa*C]``, and a steering
    actuator with angle and rate limits (:class:`rmpc_env.plant.SingleTrackPlant`,
    RK4 at ``plant_frequency``). A forward obstacle stands in the ego lane; at
    ``warning_time_s`` a V2X warning asks for a lane change to the adjacent
    ``target_lane``. Scenarios (:mod:`rmpc_env.scenarios`):

    - ``normal``: the obstacle and the warning;
    - ``aggressive``: plus a fast human vehicle in the target lane that passes the ego
      during the lane change and does not yield;
    - ``unexpected``: plus a pedestrian hidden in a blind spot at the road edge who
      emerges and walks into the target lane ahead of the obstacle.

    Coordinates: world frame of highway-env, ``x`` along the road, ``y`` lateral, ``psi``
    from ``+x`` towards ``+y``; lane ``i`` has its centre at ``y = i * lane_width``; the
    ego starts at ``x = 0`` in the centre of ``ego_lane``.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``, mapped to the physical command:

    | action_type | command | unit |
    |---|---|---|
    | ``"steering_rate"`` (default) | ``a * steering_rate_max`` front-wheel steering rate | rad/s |
    | ``"steering_angle"`` | ``a * steering_angle_max`` front-wheel angle target (the actuator rate-limits it) | rad |

    Values outside ``[-1, 1]`` are clipped (``info["action_clipped"]``); NaN/inf or a
    wrong shape raises ``ValueError``. The actuator applies its physical limits and
    ``info`` reports whether the rate or the angle limit was active.

    ## Observation Space

    A ``Dict`` of ``float32`` boxes with finite bounds, SI units (values are clipped to
    the bounds):

    | key | shape | entries | bounds |
    |---|---|---|---|
    | ``ego`` | (7,) | ``x`` (m), ``y`` (m), ``psi`` (rad, wrapped), ``vy`` body lateral velocity (m/s), ``r`` yaw rate (rad/s), ``delta`` front wheel angle (rad), ``vx`` (m/s) | ±1e5, ±100, ±pi, ±60, ±10, ±steering_angle_max, [0, 60] |
    | ``objects`` | (N, 8) | N = ``observation_objects`` nearest road users within ``perception_range`` (centre distance), nearest first, zero rows padded: ``present`` (0/1), ``dx``, ``dy`` relative position in world axes (m), ``vx``, ``vy`` world velocity (m/s), ``length``, ``width`` (m), ``kind`` (1 vehicle, 2 pedestrian, 3 static obstacle) | [0,1], ±perception_range, ±60, [0,30], [0,10], [0,3] |
    | ``road`` | (lanes_count + 2,) | lane centre ``y`` of lanes 0..L-1, then road edges ``y_min``, ``y_max`` (m) | ±100 |
    | ``v2x`` | (3,) | ``warning`` (0/1), ``target_lane_y`` (m), ``time_since_warning`` (s, 0 before) | [0,1], ±100, [0, 1000] |

    A hidden pedestrian is not in ``objects`` until it is visible (it emerges from its
    blind spot when it starts walking). ``gymnasium.wrappers.FlattenObservation``
    gives a flat ``(7 + 8N + L + 5,)`` vector for RL.

    ## Rewards

    Per step, with ``y_ref`` the ego-lane centre before the warning and the target-lane
    centre after it, ``w`` the lane width and ``a`` the normalized action:

    - ``lane_reward * (1 - min(|y - y_ref| / w, 1))`` (default weight 0.5), dense
      progress towards the target lane;
    - ``heading_reward * (1 - min(|psi| / 0.5, 1))`` (0.1), stability;
    - ``- steering_penalty * a^2`` for ``steering_rate`` (``(a - a_prev)^2 / 4`` for
      ``steering_angle``) (0.1), smoothness;
    - ``+ completion_reward`` (0.5) once, at the step the lane change completes
      (``|y - y_target| <= lane_change_tolerance_m`` and ``|psi| <= 0.05`` rad after the
      warning);
    - on a collision the step reward is ``collision_reward`` (-1), off-road it is
      ``offroad_reward`` (-1), and the episode terminates.

    A step reward lies in about ``[-1, 1.1]``. The terms are in ``info["rewards"]``.

    ## Starting State

    The ego is at ``(0, ego_lane * lane_width)``, heading 0, at rest laterally, steering
    0. Scenario parameters are the defaults of :mod:`rmpc_env.scenarios`, or drawn from
    their documented ranges with ``randomize_scenario=True``. The plant stiffness is
    nominal (``fixed``, times ``stiffness_factors``), log-uniform in the box per episode
    (``episode``, default), or ``C * kappa**sin(2 pi f t + phi)`` with ``f`` uniform in
    ``stiffness_variation_hz`` and a random phase per tyre (``time_varying``). Background
    IDM vehicles (``vehicles_count``) drive in the other lanes and far ahead in the
    target lane. All randomness comes from the env's seeded ``np_random``.

    ## Episode End

    1. Termination: the ego collides with any road user (highway-env collision check).
    2. Termination: the ego's centre leaves the road (``y`` outside ``[y_min, y_max]``).
    3. Truncation: ``duration`` seconds (default 15 s, 300 steps at 20 Hz).

    ## Info

    ``time_s``, ``plant_Cf``, ``plant_Cr`` (N/rad per tyre, true now), ``road_mu``,
    ``v2x_warning``, ``target_lane_y``, ``crashed``, ``offroad``, ``pedestrian_visible``,
    ``steering_cmd`` (physical command after clipping the action), ``steering_rate_applied``
    (mean over the step, rad/s), ``steering_angle`` (rad), ``action_clipped``,
    ``rate_limited``, ``angle_limited``, ``lane_change_completed``, ``min_distance_m``
    (smallest bounding-box clearance to any other road user over the step's frames, m,
    0 on contact, ``inf`` if there is none), ``scenario``, ``rewards``.

    ## Arguments

    ``gym.make("RmpcLaneChange-v0", config={...}, render_mode=None | "rgb_array" | "human")``;
    ``config`` keys and defaults are :func:`rmpc_env.config.default_config` (for example
    ``scenario``, ``road_mu``, ``kappa``, ``speed``, ``lanes_count``, ``vehicles_count``,
    ``policy_frequency``, ``simulation_frequency`` (traffic frames), ``plant_frequency``
    (RK4), ``duration``, ``steering_angle_max``, ``steering_rate_max``, ``action_type``,
    ``stiffness_mode``, ``scenario_params``, ``randomize_scenario``). Unknown keys or
    out-of-range values raise ``ValueError``. ``reset(options={"config": {...}})``
    reconfigures. :meth:`inject_pedestrian` adds a crossing pedestrian at any time.
    The registered ``max_episode_steps`` (300) matches the default ``duration`` and
    ``policy_frequency``; pass ``max_episode_steps`` to ``gym.make`` if you change them.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self._space_signature = None
        self.observation_space = None
        self.action_space = None
        super().__init__(config=config, render_mode=render_mode)

    # ----------------------------------------------------------- configuration
    @classmethod
    def default_config(cls) -> dict:
        """See :func:`rmpc_env.config.default_config`."""
        return _default_config()

    def configure(self, config: dict | None) -> None:
        """Merge ``config`` into the current configuration and validate the result.

        :raises ValueError: unknown key or value out of range (the configuration is unchanged)
        """
        if config is not None and not isinstance(config, dict):
            raise ValueError(f"config must be a dict, got {type(config).__name__}")
        merged = dict(self.config)
        if config:
            merged.update(config)
        merged = validate_config(merged)
        if merged["offscreen_rendering"] is None:
            merged["offscreen_rendering"] = self.render_mode != "human"
        self.config = merged

    def update_metadata(self, video_real_time_ratio: float = 1) -> None:
        self.metadata = {**type(self).metadata, "render_fps": int(video_real_time_ratio * self.config["policy_frequency"])}

    # ------------------------------------------------------------------ spaces
    def define_spaces(self) -> None:
        """Build the action and observation spaces (once per shape-relevant configuration)."""
        cfg = self.config
        self.observation_type = _EnvObservation(self)
        self.action_type = None
        signature = (cfg["observation_objects"], cfg["lanes_count"], cfg["perception_range"], cfg["steering_angle_max"])
        if signature == self._space_signature:
            return
        self._space_signature = signature
        n, lanes, rng, amax = signature
        f32 = np.float32
        ego_hi = np.array([_POSITION_X_MAX, _POSITION_Y_MAX, math.pi, _SPEED_MAX, _YAW_RATE_MAX, amax, _SPEED_MAX], dtype=f32)
        ego_lo = -ego_hi
        ego_lo[6] = 0.0
        obj_hi = np.array([1.0, rng, rng, _SPEED_MAX, _SPEED_MAX, 30.0, 10.0, 3.0], dtype=f32)
        obj_lo = np.array([0.0, -rng, -rng, -_SPEED_MAX, -_SPEED_MAX, 0.0, 0.0, 0.0], dtype=f32)
        self.observation_space = spaces.Dict(
            {
                "ego": spaces.Box(ego_lo, ego_hi, dtype=f32),
                "objects": spaces.Box(np.tile(obj_lo, (n, 1)), np.tile(obj_hi, (n, 1)), dtype=f32),
                "road": spaces.Box(-_POSITION_Y_MAX, _POSITION_Y_MAX, shape=(lanes + 2,), dtype=f32),
                "v2x": spaces.Box(
                    np.array([0.0, -_POSITION_Y_MAX, 0.0], dtype=f32),
                    np.array([1.0, _POSITION_Y_MAX, _TIME_MAX], dtype=f32),
                    dtype=f32,
                ),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=f32)
        self._obs_bounds = {k: (s.low, s.high) for k, s in self.observation_space.spaces.items()}

    # ------------------------------------------------------------------- reset
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode (highway-env's ``AbstractEnv.reset`` without its action sampling).

        :param seed: seeds the env's ``np_random`` (scenario, stiffness, traffic)
        :param options: ``{"config": {...}}`` reconfigures before the reset (validated)
        """
        if options and "config" in options:
            self.configure(options["config"])  # validate before touching the RNG or the scene
        super(AbstractEnv, self).reset(seed=seed)
        self.update_metadata()
        self.define_spaces()
        self.steps = 0
        self.done = False
        self._reset()
        obs = self._observe()
        info = self._info(obs)
        if self.render_mode == "human":
            self.render()
        return obs, info

    # ------------------------------------------------------------------- scene
    @property
    def steering_limits(self) -> SteeringLimits:
        """The actuator limits of the current configuration."""
        return SteeringLimits(self.config["steering_angle_max"], self.config["steering_rate_max"])

    @property
    def lane_centres(self) -> list[float]:
        """``y`` of each lane centre (m)."""
        w = self.config["lane_width"]
        return [i * w for i in range(self.config["lanes_count"])]

    @property
    def road_edges(self) -> tuple[float, float]:
        """``(y_min, y_max)`` of the road (m)."""
        w = self.config["lane_width"]
        return -0.5 * w, (self.config["lanes_count"] - 0.5) * w

    @property
    def target_lane_y(self) -> float:
        """Centre ``y`` of the V2X target lane (m)."""
        return self.config["target_lane"] * self.config["lane_width"]

    def _reset(self) -> None:
        cfg = self.config
        rng = self.np_random
        self.scenario: ScenarioParams = scenario_params(
            cfg["scenario"], rng, cfg["randomize_scenario"], cfg["scenario_params"]
        )
        self._sample_stiffness(rng)
        self._frames_per_step = cfg["simulation_frequency"] // cfg["policy_frequency"]
        self._frame_dt = 1.0 / cfg["simulation_frequency"]
        self._max_frames = int(round(cfg["duration"] * cfg["simulation_frequency"]))
        self.time = 0.0
        self.v2x_warning = False
        self.warning_started_s: float | None = None
        self.lane_change_completed = False
        self._completion_this_step = False
        self._prev_action = 0.0
        self.pedestrians: list[Pedestrian] = []
        self._create_road()
        self._create_vehicles()
        self._update_warning()
        self._step_info = self._actuator_info(0.0, False, 0.0)
        self._min_distance = self._clearance()
        self._last_rewards = self._zero_rewards()

    def _sample_stiffness(self, rng: np.random.Generator) -> None:
        cfg = self.config
        kappa = cfg["kappa"]
        params = VehicleParams()
        self.nominal_params = params
        self._stiffness_phase = (0.0, 0.0)
        self._stiffness_freq = (0.0, 0.0)
        if cfg["stiffness_mode"] == "fixed":
            exponents = (math.log(cfg["stiffness_factors"][0]), math.log(cfg["stiffness_factors"][1]))
            self._stiffness_log = exponents
        elif cfg["stiffness_mode"] == "episode":
            u = rng.uniform(-1.0, 1.0, size=2)
            self._stiffness_log = (float(u[0]) * math.log(kappa), float(u[1]) * math.log(kappa))
        else:  # time_varying
            lo, hi = cfg["stiffness_variation_hz"]
            self._stiffness_freq = tuple(float(f) for f in rng.uniform(lo, hi, size=2))
            self._stiffness_phase = tuple(float(p) for p in rng.uniform(0.0, 2.0 * math.pi, size=2))
            self._stiffness_log = (0.0, 0.0)

    def _stiffness_at(self, t: float) -> tuple[float, float]:
        """True ``(Cf, Cr)`` (N/rad per tyre) at time ``t`` (s)."""
        p = self.nominal_params
        if self.config["stiffness_mode"] != "time_varying":
            return p.Cf * math.exp(self._stiffness_log[0]), p.Cr * math.exp(self._stiffness_log[1])
        log_k = math.log(self.config["kappa"])
        (ff, fr), (pf, pr) = self._stiffness_freq, self._stiffness_phase
        return (
            p.Cf * math.exp(log_k * math.sin(2.0 * math.pi * ff * t + pf)),
            p.Cr * math.exp(log_k * math.sin(2.0 * math.pi * fr * t + pr)),
        )

    def _create_road(self) -> None:
        """A straight road of ``lanes_count`` lanes along ``+x`` (highway-env ``Road``)."""
        cfg = self.config
        length = _ROAD_BEHIND_M + cfg["speed"] * cfg["duration"] + 1000.0
        network = StraightRoadNetwork(cfg["lanes_count"], cfg["lane_width"], x_start=-_ROAD_BEHIND_M, length=length)
        self.road = TrafficRoad(
            network=network,
            np_random=self.np_random,
            record_history=cfg["show_trajectories"],
            neighbour_vehicles_connected_lanes=cfg["neighbour_vehicles_connected_lanes"],
        )

    def _create_vehicles(self) -> None:
        """The ego, the scenario actors and the background IDM traffic."""
        cfg, sp, rng, road = self.config, self.scenario, self.np_random, self.road
        w = cfg["lane_width"]
        y_ego = cfg["ego_lane"] * w
        y_target = self.target_lane_y
        plant = SingleTrackPlant(
            self.nominal_params,
            speed_mps=cfg["speed"],
            road_mu=cfg["road_mu"],
            limits=self.steering_limits,
            integration_hz=cfg["plant_frequency"],
            tyre=cfg["tyre"],
        )
        plant.set_stiffness(*self._stiffness_at(0.0))
        plant.reset(np.array([0.0, y_ego, 0.0, 0.0, 0.0, 0.0]))
        self.plant = plant
        ego = EgoVehicle(road, plant, command_mode=cfg["action_type"])
        road.vehicles.append(ego)
        self.controlled_vehicles = [ego]

        # forward obstacle in the ego lane
        if sp.obstacle_speed_mps > 0.0:
            self.obstacle = make_slow_vehicle(
                road, [sp.obstacle_distance_m, y_ego], sp.obstacle_speed_mps, sp.obstacle_length_m, sp.obstacle_width_m
            )
            road.vehicles.append(self.obstacle)
        else:
            self.obstacle = StaticObstacle(road, [sp.obstacle_distance_m, y_ego], sp.obstacle_length_m, sp.obstacle_width_m)
            road.objects.append(self.obstacle)

        # aggressive: a fast human vehicle in the target lane, starting behind the ego
        self.fast_vehicle = None
        if sp.fast_vehicle:
            fast = HumanVehicle(
                road,
                [-sp.fast_vehicle_gap_m, y_target],
                speed=sp.fast_vehicle_speed_mps,
                target_speed=sp.fast_vehicle_speed_mps,
                enable_lane_change=False,
            )
            fast.color = (255, 140, 0)
            fast.check_collisions = False
            if not sp.fast_vehicle_yields:
                fast.ignored = (ego,)
            road.vehicles.append(fast)
            self.fast_vehicle = fast

        # unexpected: the hidden pedestrian
        if sp.pedestrian:
            self.inject_pedestrian(
                x=cfg["speed"] * (sp.pedestrian_start_time_s + sp.pedestrian_time_to_ego_s),
                side="target",
                speed_mps=sp.pedestrian_speed_mps,
                start_time_s=sp.pedestrian_start_time_s,
                walk_m=sp.pedestrian_walk_m,
                pause_s=sp.pedestrian_pause_s,
                after=sp.pedestrian_after,
                edge_offset_m=sp.pedestrian_edge_offset_m,
            )

        self._create_background_traffic(rng, ego)

    def _create_background_traffic(self, rng: np.random.Generator, ego: EgoVehicle) -> None:
        """``vehicles_count`` IDM vehicles: alternately in the other lanes near the ego, and
        in the target lane ahead of the scene (faster than the ego, driving away)."""
        cfg, sp, road = self.config, self.scenario, self.road
        w = cfg["lane_width"]
        other_lanes = [i for i in range(cfg["lanes_count"]) if i not in (cfg["ego_lane"], cfg["target_lane"])]
        vehicle_class = HumanMobilVehicle if cfg["human_lane_changes"] else HumanVehicle
        next_x_side = {lane: -40.0 + float(rng.uniform(0.0, 10.0)) for lane in other_lanes}
        next_x_behind = -30.0
        next_x_ahead = sp.obstacle_distance_m + 80.0 + float(rng.uniform(0.0, 20.0))
        for k in range(cfg["vehicles_count"]):
            if k % 2 == 0 and other_lanes:
                lane = other_lanes[(k // 2) % len(other_lanes)]
                x = next_x_side[lane]
                next_x_side[lane] = x + float(rng.uniform(25.0, 40.0))
                speed = float(rng.uniform(14.0, 18.0))
            elif k % 2 == 0:  # two-lane road: follow the ego in its lane
                lane = cfg["ego_lane"]
                x = next_x_behind
                next_x_behind = x - float(rng.uniform(25.0, 40.0))
                speed = cfg["speed"]
            else:
                lane = cfg["target_lane"]
                x = next_x_ahead
                next_x_ahead = x + float(rng.uniform(30.0, 50.0))
                speed = float(rng.uniform(20.0, 25.0))
            v = vehicle_class(
                road, [x, lane * w], speed=speed, target_speed=speed, enable_lane_change=cfg["human_lane_changes"]
            )
            v.randomize_behavior()
            v.check_collisions = False
            road.vehicles.append(v)

    def inject_pedestrian(
        self,
        x: float,
        side: str = "target",
        speed_mps: float = 1.5,
        start_time_s: float | None = None,
        walk_m: float = 3.0,
        pause_s: float = 2.0,
        after: str = "return",
        visible_from_s: float | None = None,
        edge_offset_m: float = 1.5,
    ) -> Pedestrian:
        """Add a pedestrian who crosses into the road from one edge (at any time).

        :param x: longitudinal position (m, world frame)
        :param side: ``"min"`` (edge ``y_min``, walks towards ``+y``), ``"max"`` (edge
            ``y_max``, walks towards ``-y``) or ``"target"`` (the edge next to the target lane)
        :param speed_mps: walking speed (m/s), in (0, 5]
        :param start_time_s: env time when it starts walking (s); ``None`` = now
        :param walk_m: distance walked into the road (m), in [0, 30]
        :param pause_s: time standing before walking back (s), >= 0
        :param after: ``"return"`` (walks back out) or ``"stop"`` (stays on the road)
        :param visible_from_s: env time from which it is observable; ``None`` = ``start_time_s``
            (hidden in a blind spot until it starts walking)
        :param edge_offset_m: start distance outside the road edge (m), >= 0
        :return: the pedestrian (in ``env.unwrapped.road.vehicles``)
        """
        if self.road is None:
            raise ValueError("inject_pedestrian needs a scene: call reset() first")
        if side == "target":
            side = "min" if self.config["target_lane"] < self.config["ego_lane"] else "max"
        if side not in ("min", "max"):
            raise ValueError(f"side must be 'min', 'max' or 'target', got {side!r}")
        start_time_s = self.time if start_time_s is None else start_time_s
        for name, value, lo, hi in (
            ("x", x, -1e5, 1e5),
            ("speed_mps", speed_mps, 1e-3, 5.0),
            ("start_time_s", start_time_s, 0.0, 1e4),
            ("walk_m", walk_m, 0.0, 30.0),
            ("pause_s", pause_s, 0.0, 1e4),
            ("edge_offset_m", edge_offset_m, 0.0, 10.0),
        ):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float, np.floating, np.integer))
                or not (math.isfinite(value) and lo <= value <= hi)
            ):
                raise ValueError(f"inject_pedestrian: {name} must be a number in [{lo}, {hi}], got {value!r}")
        if after not in ("return", "stop"):
            raise ValueError(f"inject_pedestrian: after must be 'return' or 'stop', got {after!r}")
        if visible_from_s is not None and not (isinstance(visible_from_s, (int, float)) and math.isfinite(visible_from_s)):
            raise ValueError(f"inject_pedestrian: visible_from_s must be a finite time (s) or None, got {visible_from_s!r}")
        y_min, y_max = self.road_edges
        y0, direction = (y_min - edge_offset_m, +1) if side == "min" else (y_max + edge_offset_m, -1)
        pedestrian = Pedestrian(
            self.road,
            x=float(x),
            y0=y0,
            direction=direction,
            speed_mps=float(speed_mps),
            start_time_s=float(start_time_s),
            walk_m=float(walk_m),
            pause_s=float(pause_s),
            after=after,
            visible_from_s=visible_from_s,
            time_s=self.time,
        )
        self.road.vehicles.append(pedestrian)
        self.pedestrians.append(pedestrian)
        return pedestrian

    # -------------------------------------------------------------------- step
    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """One control period: validate and map the action, simulate, observe, reward.

        :param action: shape (1,) (or a scalar) in [-1, 1]; clipped if outside
        :raises ValueError: NaN/inf or a wrong shape
        """
        if self.road is None:
            raise ValueError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.size != 1 or a.ndim > 1:
            raise ValueError(f"action must have shape (1,) (a single normalized steering command), got shape {a.shape}")
        value = float(a.reshape(-1)[0])
        if not math.isfinite(value):
            raise ValueError(f"action must be finite, got {value!r}")
        clipped = min(max(value, -1.0), 1.0)
        self._simulate(clipped, clipped != value)
        obs = self._observe()
        reward = self._reward(clipped)
        terminated = self._is_terminated()
        truncated = self._is_truncated()
        info = self._info(obs, clipped)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _simulate(self, action: float | None = None, action_clipped: bool = False) -> None:
        """Hold the command for one control period: ``simulation_frequency / policy_frequency``
        traffic frames, each integrating the ego plant with RK4 at ``plant_frequency``."""
        cfg = self.config
        action = 0.0 if action is None else float(action)
        ego: EgoVehicle = self.vehicle
        if cfg["action_type"] == "steering_rate":
            command = action * cfg["steering_rate_max"]
        else:
            command = action * cfg["steering_angle_max"]
        ego.command = command
        ego.reset_actuator_log()
        delta_before = self.plant._s[5]
        min_distance = math.inf
        time_varying = cfg["stiffness_mode"] == "time_varying"
        self._completion_this_step = False
        for frame in range(self._frames_per_step):
            if time_varying:
                self.plant.set_stiffness(*self._stiffness_at(self.time))
            self.road.act()
            self.road.step(self._frame_dt)
            self.steps += 1
            self.time = self.steps * self._frame_dt
            self._update_warning()
            min_distance = min(min_distance, self._clearance())
            if frame < self._frames_per_step - 1:
                self._automatic_rendering()
        self.enable_auto_render = False
        if time_varying:
            self.plant.set_stiffness(*self._stiffness_at(self.time))
        self._min_distance = min_distance
        rate_applied = (self.plant._s[5] - delta_before) * cfg["policy_frequency"]
        self._step_info = self._actuator_info(command, action_clipped, rate_applied)
        self._update_completion()

    def _actuator_info(self, command: float, action_clipped: bool, rate_applied: float) -> dict[str, Any]:
        ego = self.vehicle
        return {
            "steering_cmd": float(command),
            "steering_rate_applied": float(rate_applied),
            "action_clipped": bool(action_clipped),
            "rate_limited": bool(ego.rate_limited),
            "angle_limited": bool(ego.angle_limited),
        }

    def _update_warning(self) -> None:
        if not self.v2x_warning and self.time >= self.scenario.warning_time_s - 1e-9:
            self.v2x_warning = True
            self.warning_started_s = self.scenario.warning_time_s

    def _update_completion(self) -> None:
        if self.lane_change_completed or not self.v2x_warning:
            return
        _x, y, psi = self.plant._s[:3]
        if abs(y - self.target_lane_y) <= self.config["lane_change_tolerance_m"] and abs(psi) <= 0.05:
            self.lane_change_completed = True
            self._completion_this_step = True

    def _clearance(self) -> float:
        """Smallest clearance between the ego's axis-aligned bounding box and the others' (m)."""
        ego = self.vehicle
        ex, ey = float(ego.position[0]), float(ego.position[1])
        half_l, half_w = 0.5 * ego.LENGTH, 0.5 * ego.WIDTH
        best = math.inf
        for other in self.road.vehicles + self.road.objects:
            if other is ego:
                continue
            p = other.position
            gx = abs(float(p[0]) - ex) - half_l - 0.5 * other.LENGTH
            gy = abs(float(p[1]) - ey) - half_w - 0.5 * other.WIDTH
            if isinstance(other, Pedestrian) and abs(math.sin(other.heading)) > 0.5:  # rotated footprint
                gx = abs(float(p[0]) - ex) - half_l - 0.5 * other.WIDTH
                gy = abs(float(p[1]) - ey) - half_w - 0.5 * other.LENGTH
            d = math.hypot(max(gx, 0.0), max(gy, 0.0))
            if d < best:
                best = d
        return best

    # ------------------------------------------------------------- observation
    def _observe(self) -> dict[str, np.ndarray]:
        cfg = self.config
        x, y, psi, vy, r, delta = self.plant._s
        vx = self.plant.speed_mps
        psi_wrapped = math.atan2(math.sin(psi), math.cos(psi))
        ego = np.array([x, y, psi_wrapped, vy, r, delta, vx], dtype=np.float32)

        n = cfg["observation_objects"]
        range2 = cfg["perception_range"] ** 2
        candidates = []
        ego_vehicle = self.vehicle
        for other in self.road.vehicles + self.road.objects:
            if other is ego_vehicle or (isinstance(other, Pedestrian) and not other.visible):
                continue
            p = other.position
            dx, dy = float(p[0]) - x, float(p[1]) - y
            d2 = dx * dx + dy * dy
            if d2 <= range2:
                candidates.append((d2, dx, dy, other))
        candidates.sort(key=lambda c: c[0])
        objects = np.zeros((n, 8), dtype=np.float32)
        for row, (_d2, dx, dy, other) in enumerate(candidates[:n]):
            vel = other.velocity
            ovx, ovy = float(vel[0]), float(vel[1])
            length, width = other.LENGTH, other.WIDTH
            if isinstance(other, Pedestrian):
                length = width = max(other.LENGTH, other.WIDTH)
            objects[row] = (1.0, dx, dy, ovx, ovy, length, width, kind_of(other))

        y_min, y_max = self.road_edges
        road = np.array([*self.lane_centres, y_min, y_max], dtype=np.float32)
        since = self.time - self.warning_started_s if self.v2x_warning else 0.0
        v2x = np.array([1.0 if self.v2x_warning else 0.0, self.target_lane_y, since], dtype=np.float32)
        obs = {"ego": ego, "objects": objects, "road": road, "v2x": v2x}
        for key, (lo, hi) in self._obs_bounds.items():
            np.clip(obs[key], lo, hi, out=obs[key])
        return obs

    # ------------------------------------------------------------------ reward
    def _zero_rewards(self) -> dict[str, float]:
        return {"lane": 0.0, "heading": 0.0, "steering": 0.0, "completion": 0.0, "collision": 0.0, "offroad": 0.0}

    def _rewards(self, action: float) -> dict[str, float]:
        """Reward terms, each in [0, 1] (see the class docstring)."""
        cfg = self.config
        _x, y, psi = self.plant._s[:3]
        y_ref = self.target_lane_y if self.v2x_warning else cfg["ego_lane"] * cfg["lane_width"]
        if cfg["action_type"] == "steering_rate":
            steering = action * action
        else:
            steering = 0.25 * (action - self._prev_action) ** 2
        return {
            "lane": 1.0 - min(abs(y - y_ref) / cfg["lane_width"], 1.0),
            "heading": 1.0 - min(abs(psi) / 0.5, 1.0),
            "steering": steering,
            "completion": 1.0 if self._completion_this_step else 0.0,
            "collision": 1.0 if self.vehicle.crashed else 0.0,
            "offroad": 1.0 if self._offroad() else 0.0,
        }

    def _reward(self, action: float) -> float:
        cfg = self.config
        terms = self._rewards(action)
        self._last_rewards = terms
        self._prev_action = float(action)
        if terms["collision"]:
            return float(cfg["collision_reward"])
        if terms["offroad"]:
            return float(cfg["offroad_reward"])
        return float(
            cfg["lane_reward"] * terms["lane"]
            + cfg["heading_reward"] * terms["heading"]
            - cfg["steering_penalty"] * terms["steering"]
            + cfg["completion_reward"] * terms["completion"]
        )

    def _offroad(self) -> bool:
        y_min, y_max = self.road_edges
        y = self.plant._s[1]
        return y < y_min or y > y_max

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed or self._offroad())

    def _is_truncated(self) -> bool:
        return self.steps >= self._max_frames

    def _info(self, obs: dict, action: Any = None) -> dict[str, Any]:
        Cf, Cr = self.plant.Cf, self.plant.Cr
        info = {
            "time_s": float(self.time),
            "plant_Cf": float(Cf),
            "plant_Cr": float(Cr),
            "road_mu": float(self.plant.road_mu),
            "v2x_warning": bool(self.v2x_warning),
            "target_lane_y": float(self.target_lane_y),
            "crashed": bool(self.vehicle.crashed),
            "offroad": bool(self._offroad()),
            "pedestrian_visible": any(p.visible for p in self.pedestrians),
            **self._step_info,
            "steering_angle": float(self.plant._s[5]),
            "lane_change_completed": bool(self.lane_change_completed),
            "min_distance_m": float(self._min_distance),
            "scenario": self.config["scenario"],
            "rewards": dict(self._last_rewards),
        }
        return info
