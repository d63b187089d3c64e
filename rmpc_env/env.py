"""``RmpcLaneChange-v0``: emergency lane change on a slippery road, on highway-env traffic."""

from __future__ import annotations

import math
import warnings
from types import MappingProxyType
from typing import Any

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv

from rmpc_env.action import SteeringAction
from rmpc_env.commonroad import CommonRoadScene, load_scene
from rmpc_env.config import COMMONROAD_KEYS, COMMONROAD_SCENARIO, validate_config, validate_reset_options
from rmpc_env.config import default_config as _default_config
from rmpc_env.limits import SteeringLimits
from rmpc_env.longitudinal import MIN_SPEED_MPS, IDMSpeedControl, ego_speed_control
from rmpc_env.model import VehicleParams
from rmpc_env.observation import LaneChangeObservation, NormalizedLaneChangeObservation
from rmpc_env.path import ArcPath, PathFrame
from rmpc_env.plant import SingleTrackPlant
from rmpc_env.replay import ReplayedVehicle
from rmpc_env.scenarios import FIELD_RANGES, PEDESTRIAN_AFTER, SCENARIO_SPEED_MPS, ScenarioParams, scenario_params
from rmpc_env.sensors import ActuatorDelay, SensorModel
from rmpc_env.settings import ControlSettings
from rmpc_env.spec import CONTROL_INFO_KEY, REWARD_TERMS
from rmpc_env.stiffness import StiffnessSchedule
from rmpc_env.traffic import PRUNE_BEHIND_M as _PRUNE_BEHIND_M
from rmpc_env.traffic import (
    EgoVehicle,
    HumanMobilVehicle,
    HumanVehicle,
    Pedestrian,
    StaticObstacle,
    StraightRoadNetwork,
    TrafficRoad,
    clearance,
    make_slow_vehicle,
    prune_behind,
)

__all__ = ["RmpcLaneChangeEnv", "control_settings"]

_ROAD_BEHIND_M = 300.0  # lanes start this far behind the ego start
_SPEED_LIMIT_MPS = 30.0  # lanes' speed limit at the scenarios' 15 m/s (highway-env's IDM clips target speeds to it)
_COMPLETION_HEADING_RAD = 0.05  # largest |psi| of a completed lane change
_HEADING_SCALE_RAD = 0.5  # |psi| at which the heading term reaches 0


def _missing_display() -> str | None:
    """Why a ``render_mode="human"`` window would show nothing here, or ``None`` if there is a display.

    Without one, pygame's SDL falls back to its offscreen driver: highway-env's viewer then draws
    into an invisible window, without an error.
    """
    import os
    import sys

    driver = os.environ.get("SDL_VIDEODRIVER", "")
    if driver in ("offscreen", "dummy"):
        return f"SDL_VIDEODRIVER={driver!r} renders nowhere"
    if driver == "" and os.name == "posix" and sys.platform != "darwin":
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            return "neither DISPLAY nor WAYLAND_DISPLAY is set (no display)"
    return None


class RmpcLaneChangeEnv(AbstractEnv):
    """
    ## Description

    An emergency lane change on a straight highway (highway-env road and IDM traffic).
    The ego vehicle drives at constant speed (default 15 m/s, no braking) and is steered
    only; with ``ego_speed_control="idm"`` (the default of ``commonroad``) an env-side IDM layer
    brakes it behind the road user ahead in its lane (:mod:`rmpc_env.longitudinal`), the action
    staying the steering command. It is a nonlinear dynamic single-track vehicle with Fiala tyres (peak force
    ``road_mu * Fz``), cornering stiffness in ``[C/kappa, kappa*C]``
    (:class:`rmpc_env.stiffness.StiffnessSchedule`), and a steering actuator with angle
    and rate limits (:class:`rmpc_env.plant.SingleTrackPlant`, RK4 at
    ``plant_frequency``). A forward obstacle stands in the ego lane; at
    ``warning_time_s`` a V2X warning asks for a lane change to the adjacent
    ``target_lane``. Scenarios (:mod:`rmpc_env.scenarios`):

    - ``normal``: the obstacle and the warning;
    - ``aggressive``: plus a fast human vehicle in the target lane that passes the ego
      during the lane change and does not yield;
    - ``unexpected``: plus a pedestrian hidden in a blind spot at the road edge who
      emerges and walks into the target lane ahead of the obstacle;
    - ``commonroad``: a recorded CommonRoad scene (``commonroad_file``, :mod:`rmpc_env.commonroad`):
      its lanes, its ego start and speed, its vehicles replayed along their recordings
      (:class:`rmpc_env.replay.ReplayedVehicle`, IDM once a recording ends), no forward obstacle
      and no background traffic; the V2X warning of ``normal`` and, with
      ``commonroad_pedestrian=True``, the pedestrian of ``unexpected``. The file sets ``speed``,
      ``lanes_count``, ``lane_width``, ``ego_lane``, ``target_lane`` and ``duration`` (the end of
      the goal's time interval); success is its goal region reached (``info["goal_reached"]``).
      A later ``configure`` to another scenario returns those keys to :meth:`default_config`'s values
      unless it gives them.

    A curved road (``road_curvature != 0``, an arc; or a CommonRoad scene) keeps the frame below
    as path coordinates of the ego lane's centre line (:mod:`rmpc_env.path`): ``x`` the arc length,
    ``y`` the lateral position, ``psi`` the heading relative to the road; the observation then has
    the key ``road_curvature`` (1,), the road's curvature at the ego (1/m), and the clearance is
    measured on the world shapes.

    Coordinates: world frame of highway-env, ``x`` along the road, ``y`` lateral, ``psi``
    from ``+x`` towards ``+y``; lane ``i`` has its centre at ``y = i * lane_width``; the
    ego starts at ``x = 0`` in the centre of ``ego_lane``.

    ## Action Space

    ``Box(-1, 1, (1,), float32)`` (:class:`rmpc_env.action.SteeringAction`), mapped to the
    physical command held over the control period:

    | action_type | command | unit |
    |---|---|---|
    | ``"steering_rate"`` (default) | ``a * steering_rate_max`` front-wheel steering rate | rad/s |
    | ``"steering_angle"`` | ``a * steering_angle_max`` front-wheel angle target of the steering servo | rad |

    Values outside ``[-1, 1]`` are clipped (``info["action_clipped"]``); NaN/inf or a
    shape other than ``(1,)`` (or a scalar) raises ``ValueError``. A rate command is
    integrated (rate clipped to ``steering_rate_max``, angle held inside
    ``steering_angle_max``). An angle command drives a rate-limited first-order servo,
    ``d delta/dt = clip((delta_cmd - delta) / tau, -steering_rate_max, steering_rate_max)``
    with ``tau = steering_servo_time_constant_s`` (default 0.03 s: small-signal bandwidth
    ``1 / (2 pi tau)`` = 5.3 Hz, -3 dB; 63 % of a small step after ``tau``, 95 % after
    ``3 tau``; steps larger than ``tau * steering_rate_max`` = 0.018 rad move at the rate
    limit first), integrated exactly (:func:`rmpc_env.plant.servo_angle`). ``info``
    reports what the command asked for over the control period and whether the actuator
    saturated (below).

    ## Observation Space

    With ``observation_mode="physical"`` (default), a ``Dict`` of ``float32`` boxes with finite
    bounds, SI units, values clipped to the bounds
    (:class:`rmpc_env.observation.LaneChangeObservation`; the feature indices are
    :class:`rmpc_env.spec.Ego`, :class:`~rmpc_env.spec.Obj`, :class:`~rmpc_env.spec.V2X`):

    | key, shape | index | feature | unit | min | max |
    |---|---|---|---|---|---|
    | ``ego`` (7,) | ``Ego.X`` = 0 | ``x`` position | m | -1e5 | 1e5 |
    | | ``Ego.Y`` = 1 | ``y`` position | m | -100 | 100 |
    | | ``Ego.PSI`` = 2 | heading ``psi``, wrapped to [-pi, pi] | rad | -pi | pi |
    | | ``Ego.VY`` = 3 | body lateral velocity ``vy`` | m/s | -60 | 60 |
    | | ``Ego.R`` = 4 | yaw rate ``r`` | rad/s | -10 | 10 |
    | | ``Ego.DELTA`` = 5 | front wheel angle ``delta`` | rad | -steering_angle_max | steering_angle_max |
    | | ``Ego.VX`` = 6 | longitudinal speed ``vx`` | m/s | 0 | 60 |
    | ``objects`` (8N,), per row | ``Obj.PRESENT`` = 0 | 1 for a road user, 0 for a padding row | - | 0 | 1 |
    | | ``Obj.DX``, ``Obj.DY`` = 1, 2 | position relative to the ego, world axes | m | -perception_range | perception_range |
    | | ``Obj.VX``, ``Obj.VY`` = 3, 4 | world velocity | m/s | -60 | 60 |
    | | ``Obj.LENGTH`` = 5 | length | m | 0 | 30 |
    | | ``Obj.WIDTH`` = 6 | width | m | 0 | 10 |
    | | ``Obj.KIND`` = 7 | :class:`rmpc_env.spec.Kind`: 1 vehicle, 2 pedestrian, 3 static obstacle | - | 0 | 3 |
    | ``road`` (L + 2,) | 0 .. L-1 | ``y`` of the lane centres 0 .. L-1 (``L = lanes_count``) | m | -100 | 100 |
    | | L, L+1 | road edges ``y_min``, ``y_max`` | m | -100 | 100 |
    | ``v2x`` (4,) | ``V2X.WARNING`` = 0 | 1 once the V2X warning is on, else 0 | - | 0 | 1 |
    | | ``V2X.TARGET_LANE_Y`` = 1 | ``y`` of the target lane centre | m | -100 | 100 |
    | | ``V2X.TIME_SINCE_WARNING`` = 2 | time since the warning, 0 before it | s | 0 | 1000 |
    | | ``V2X.ROAD_MU_ESTIMATE`` = 3 | road adhesion estimate ``road_mu * (1 + e)`` (below) | - | 0 | 2 |

    ``objects`` holds N = ``observation_objects`` rows of 8 one after the other (a 1-D box): row
    ``i`` is ``objects[8 i : 8 i + 8]``, in the order of :class:`rmpc_env.spec.Obj`, and
    :func:`rmpc_env.spec.object_rows` ``(obs)`` gives the ``(N, 8)`` rows (a view). The rows
    are the nearest road users within
    ``perception_range`` (centre distance), nearest first, then zero rows; a pedestrian's
    length and width are both its larger side. The adhesion estimate is sent with the V2X
    message from the start of the episode: ``e`` is drawn once per episode, uniform in
    ``[-road_mu_estimate_error, road_mu_estimate_error]`` (default error 0: the true ``road_mu``).
    A hidden pedestrian is not in ``objects`` until it is visible (it emerges from its
    blind spot when it starts walking). ``gymnasium.wrappers.FlattenObservation``
    gives a flat ``(7 + 8N + L + 6,)`` vector for RL.

    ``observation_mode="normalized"`` (:class:`rmpc_env.observation.NormalizedLaneChangeObservation`,
    for RL without a normalization wrapper) observes the same scene ego-relative and scaled:
    a ``Dict`` of 1-D ``float32`` boxes, every value the formula below of the physical
    observation above (same time step), clipped to the bounds, all within ``[-1, 1]``.
    ``objects`` has the physical layout (N rows of 8 one after the other, :func:`~rmpc_env.spec.object_rows`);
    ``road`` and ``v2x`` keep their indices; ``ego`` drops ``x`` and
    has the indices :class:`rmpc_env.spec.EgoNormalized`. With ``w`` = ``lane_width``, ``W`` =
    ``lanes_count * w`` (the road width), ``y`` the ego's ``y`` and the scales of
    :mod:`rmpc_env.observation` (``HEADING_SCALE_RAD`` = 0.5, ``LATERAL_SPEED_SCALE_MPS`` = 5,
    ``YAW_RATE_SCALE_RADPS`` = 1, ``SPEED_MAX_MPS`` = 60, ``RELATIVE_SPEED_SCALE_MPS`` = 30,
    ``LENGTH_MAX_M`` = 30, ``WIDTH_MAX_M`` = 10, ``WARNING_TIME_SCALE_S`` = 10,
    ``ROAD_MU_ESTIMATE_MAX`` = 2):

    | key, shape | index | value (then clipped to [min, max]) | min | max |
    |---|---|---|---|---|
    | ``ego`` (7,) | ``EgoNormalized.REFERENCE_LANE_OFFSET`` = 0 | ``(y - y_ref) / w`` | -1 | 1 |
    | | ``EgoNormalized.LANE_OFFSET`` = 1 | ``(y - y_lane) / (w / 2)`` | -1 | 1 |
    | | ``EgoNormalized.PSI`` = 2 | ``psi / 0.5`` (wrapped ``psi``) | -1 | 1 |
    | | ``EgoNormalized.VY`` = 3 | ``vy / 5`` | -1 | 1 |
    | | ``EgoNormalized.R`` = 4 | ``r / 1`` | -1 | 1 |
    | | ``EgoNormalized.DELTA`` = 5 | ``delta / steering_angle_max`` | -1 | 1 |
    | | ``EgoNormalized.VX`` = 6 | ``vx / 60`` | 0 | 1 |
    | ``objects`` (8N,), per row | ``Obj.PRESENT`` = 0 | ``present`` | 0 | 1 |
    | | ``Obj.DX`` = 1 | ``dx / perception_range`` | -1 | 1 |
    | | ``Obj.DY`` = 2 | ``dy / W`` | -1 | 1 |
    | | ``Obj.VX``, ``Obj.VY`` = 3, 4 | ``present * (v - v_ego) / 30``, velocity relative to the ego's | -1 | 1 |
    | | ``Obj.LENGTH``, ``Obj.WIDTH`` = 5, 6 | ``length / 30``, ``width / 10`` | 0 | 1 |
    | | ``Obj.KIND`` = 7 | ``kind / 3`` (0 for a padding row) | 0 | 1 |
    | ``road`` (L + 2,) | 0 .. L+1 | ``(road[i] - y) / W``: lane centres and road edges relative to the ego | -1 | 1 |
    | ``v2x`` (4,) | ``V2X.WARNING`` = 0 | ``warning`` | 0 | 1 |
    | | ``V2X.TARGET_LANE_Y`` = 1 | ``(target_lane_y - y) / W`` | -1 | 1 |
    | | ``V2X.TIME_SINCE_WARNING`` = 2 | ``time_since_warning / 10`` | 0 | 1 |
    | | ``V2X.ROAD_MU_ESTIMATE`` = 3 | ``road_mu_estimate / 2`` | 0 | 1 |

    ``y_ref`` is the reward's reference: the ego-lane centre before the warning, the target-lane
    centre after it; ``y_lane`` the nearest lane centre; ``v_ego = vx (cos psi, sin psi) + vy
    (-sin psi, cos psi)`` the ego's world velocity (``v`` of a row is a world velocity). Beyond
    a scale a value saturates (a heading beyond 0.5 rad, a road user further to the side than
    the road is wide). ``env.unwrapped.physical_observation()`` returns the physical observation in either mode
    (the benchmark computes its metrics from it). Controllers that read SI units (the
    hierarchical RMPC/LQR policies, the shipped RL policy) refuse ``"normalized"`` at ``reset``.

    With ``sensor_noise``, ``sensor_delay_s`` or ``actuator_delay_s`` (:mod:`rmpc_env.sensors`; all 0 by
    default, when the observation is the true scene) the observation is what the ego's sensors measure:
    white Gaussian noise on the ego's ``x, y, psi, vy, r, delta`` and on the road users' ``dx, dy, vx,
    vy`` (``vx`` of the ego, the road and V2X exact), the whole observation ``sensor_delay_s`` old, and
    each action acting ``actuator_delay_s`` later (whole control periods; the actuator entries of
    ``info`` and the ``steering`` reward term are then of the action applied in the step). The noise is
    drawn from a child of ``np_random``'s seed sequence. ``info``, the rewards, the episode's end and
    :meth:`physical_observation` stay on the true state.

    ## Rewards

    The step reward is the weighted sum ``sum(config[f"{term}_reward"] * value)`` over
    the terms of ``info["rewards"]`` (names :data:`rmpc_env.spec.REWARD_TERMS`), each
    in [0, 1]. With ``y_ref`` the ego-lane centre before the warning and the
    target-lane centre after it, ``w`` the lane width and ``a`` the clipped action:

    | term | value | default weight |
    |---|---|---|
    | ``lane`` | ``1 - min(abs(y - y_ref) / w, 1)`` | ``lane_reward`` = 0.6 |
    | ``heading`` | ``1 - min(abs(psi) / 0.5, 1)`` | ``heading_reward`` = 0.2 |
    | ``steering`` | ``a**2`` (``steering_rate``), ``(a - a_prev)**2 / 4`` (``steering_angle``) | ``steering_reward`` = -0.2 |
    | ``completion`` | 1 at the step the lane change completes (once per episode), else 0 | ``completion_reward`` = 1.0 |
    | ``collision`` | 1 if the ego crashed, else 0 | ``collision_reward`` = -1 |
    | ``offroad`` | 1 if the ego is off the road and has not crashed, else 0 | ``offroad_reward`` = -1 |

    On a collision or off-road step the other terms are 0, so the reward is
    ``collision_reward`` (or ``offroad_reward``) alone. The lane change completes when
    ``abs(y - y_target) <= lane_change_tolerance_m`` and ``abs(psi) <= 0.05`` rad after
    the warning. With the default weights a step reward lies in ``[-1, 1.8]``.

    ## Starting State

    The ego is at ``(0, ego_lane * lane_width)``, heading 0, at rest laterally, steering
    0. Scenario parameters are the defaults of :mod:`rmpc_env.scenarios`, or drawn from
    their documented ranges with ``randomize_scenario=True``. The plant stiffness is
    nominal times ``stiffness_factors`` (``fixed``), log-uniform in the box per episode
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
    ``steering_cmd`` (physical command after clipping the action: rad/s or rad per
    ``action_type``), ``action_clipped``, the actuator entries below,
    ``lane_change_completed``, ``min_distance_m``
    (smallest distance between the ego's rotated rectangle and any other road user's, the
    shapes of highway-env's collision test, over the step's frames, m, 0 exactly when they
    intersect, ``inf`` if there is none, :func:`rmpc_env.traffic.clearance`),
    ``ego_speed_mps`` (the ego's longitudinal speed ``vx`` at the end of the step, m/s),
    ``longitudinal_acceleration_mps2`` (the acceleration it held over the step's last frame, m/s^2; 0 at
    constant speed), ``lateral_acceleration_mps2`` (the ego's body-frame lateral acceleration
    ``a_y = dvy/dt + vx r`` of the plant's state at the end of the step, from the plant's
    derivative, m/s^2, :meth:`rmpc_env.plant.SingleTrackPlant.lateral_acceleration`),
    ``scenario``, ``rewards`` (the terms above), ``is_success`` (the lane change is
    completed and the ego has neither crashed nor left the road; every step),
    ``control`` (below).

    ``info["control"]`` (key :data:`rmpc_env.spec.CONTROL_INFO_KEY`, at ``reset`` and every
    step) is a :class:`rmpc_env.settings.ControlSettings` (a frozen dataclass, also a read-only
    mapping of the keys :data:`rmpc_env.spec.CONTROL_SETTINGS`): the settings a controller must
    be designed for, read by the policies at ``reset(obs, info)``
    (:func:`rmpc_env.settings.control_settings_of`). They are the settings in effect in the
    episode, taken at ``reset``: a :meth:`configure` in the middle of an episode shows in
    ``info["control"]`` from the next ``reset`` on, when it takes effect:

    | key | value | unit |
    |---|---|---|
    | ``control_period_s`` | ``1 / policy_frequency`` | s |
    | ``steering_angle_max_rad`` | ``steering_angle_max`` | rad |
    | ``steering_rate_max_radps`` | ``steering_rate_max`` | rad/s |
    | ``action_type`` | ``"steering_rate"`` or ``"steering_angle"`` | - |
    | ``speed_mps`` | ``speed``, the ego's start speed (constant unless ``ego_speed_control="idm"``) | m/s |
    | ``lane_width_m`` | ``lane_width`` | m |
    | ``lanes_count`` | ``lanes_count`` | - |
    | ``steering_servo_time_constant_s`` | ``steering_servo_time_constant_s`` | s |
    | ``road_mu`` | ``road_mu`` | - |
    | ``observation_mode`` | ``"physical"`` or ``"normalized"`` | - |
    | ``observation_objects`` | ``observation_objects``, the rows of ``obs["objects"]`` | - |
    | ``sensor_<state>_std_<unit>`` | the standard deviations of ``sensor_noise`` (:mod:`rmpc_env.sensors`) | SI |
    | ``sensor_delay_s`` | ``sensor_delay_s`` | s |
    | ``actuator_delay_s`` | ``actuator_delay_s`` | s |

    Actuator entries, per control period ``k`` (``Ts = 1 / policy_frequency``,
    ``delta(k)`` the steering angle at its start, ``c`` = ``steering_cmd``):

    | key | ``steering_rate`` mode | ``steering_angle`` mode | unit |
    |---|---|---|---|
    | ``steering_rate_cmd`` | ``c`` | ``(c - delta(k)) / Ts`` | rad/s |
    | ``steering_angle_cmd`` | ``delta(k) + c * Ts`` | ``c`` | rad |
    | ``steering_rate_applied`` | ``(delta(k+1) - delta(k)) / Ts``, the mean applied rate | same | rad/s |
    | ``steering_angle`` | ``delta(k+1)``, the applied angle at the end of the period | same | rad |
    | ``rate_limited`` | ``action_clipped`` | ``abs(steering_rate_cmd) > steering_rate_max`` | bool |
    | ``angle_limited`` | ``abs(steering_angle_cmd) > steering_angle_max`` | ``action_clipped`` | bool |
    | ``servo_rate_saturated`` | the rate clip acted at a sub-step | the servo ran at its rate limit at a sub-step | bool |
    | ``servo_angle_saturated`` | the angle limit stopped an outward rate at a sub-step | ``False`` | bool |

    ``rate_limited`` and ``angle_limited`` say that the command asked for more than the
    limit over the control period. In both modes (strict inequalities):
    ``rate_limited = abs(steering_rate_cmd) > steering_rate_max or (rate mode and
    action_clipped)`` and ``angle_limited = abs(steering_angle_cmd) > steering_angle_max
    or (angle mode and action_clipped)``: after the action clip the commanded quantity
    itself is inside its limit, so an action outside ``[-1, 1]`` is what asked for more.
    ``servo_rate_saturated`` and ``servo_angle_saturated`` are the actuator's internal
    saturation at its plant sub-steps (``plant_frequency``): in angle mode the servo runs
    at its rate limit whenever the angle error exceeds ``tau * steering_rate_max``, also
    for a command that the period could deliver; they are not limit violations.

    ## Arguments

    ``gym.make("RmpcLaneChange-v0", config={...}, render_mode=None | "rgb_array" | "human")``;
    ``config`` keys and defaults are :func:`rmpc_env.config.default_config` (for example
    ``scenario``, ``road_mu``, ``kappa``, ``speed``, ``lanes_count``, ``vehicles_count``,
    ``policy_frequency``, ``simulation_frequency`` (traffic frames), ``plant_frequency``
    (RK4), ``duration``, ``steering_angle_max``, ``steering_rate_max``, ``action_type``,
    ``steering_servo_time_constant_s``, ``observation_mode``,
    ``stiffness_mode``, ``scenario_params``, ``randomize_scenario``, the reward weights
    ``<term>_reward``). Unknown keys or out-of-range values raise ``ValueError``; so does
    the old key ``steering_penalty`` (now ``steering_reward`` = ``-steering_penalty``).
    highway-env's ``action`` and ``observation`` configurations are refused naming this env's
    ``action_type`` and ``observation_mode`` (``config["action"]`` = one of the action types, or
    ``{"type": ...}`` of one, is an alias of ``action_type``). ``render_mode="human"`` on a
    machine without a display warns that nothing shows (the viewer draws into SDL's offscreen
    window, as highway-env's envs do there) and runs; ``"rgb_array"`` returns the frames.

    ``reset(options=...)`` takes the keys :data:`rmpc_env.config.RESET_OPTIONS`:
    ``{"config": {...}}`` reconfigures the env (for this and the next episodes), and
    ``scenario``, ``road_mu`` and ``scenario_params`` set one episode: they replace the
    configured value for the episode the reset starts (over a ``config`` given with them), and
    the next reset without them goes back to the configured ones. They are validated like
    ``config`` (a ``ValueError`` naming ``options[key]`` and what is allowed), an unknown key is
    refused listing the allowed ones, and a refused reset leaves the env as it was.
    ``env.unwrapped.episode_config`` is the configuration in effect for the episode, and
    ``info["scenario"]``, ``info["road_mu"]`` and ``info["control"]`` report it; ``env.unwrapped.config``
    keeps the configured values. :meth:`inject_pedestrian` adds a crossing pedestrian at any time.

    A configuration takes effect at the next ``reset()``, as in highway-env: an episode's
    simulation, observation, reward and info use the configuration it was reset with
    (:attr:`episode_config`, read-only), whatever ``configure(...)`` or an edit of
    ``env.unwrapped.config`` does during it, and ``info["control"]`` reports those settings (the
    viewer's keys, such as ``scaling``, are read by highway-env's renderer). The next ``reset()``
    validates the edited configuration (a bad value raises ``ValueError``; the env is unchanged).

    Road users that can no longer interact with the ego are removed after each step
    (:func:`rmpc_env.traffic.prune_behind`): those more than ``max(300 m, perception_range)``
    behind the ego (so never observed) that cannot come closer (pedestrians, obstacles and
    vehicles no faster than the ego, with no faster road user behind them). They leave
    ``road.vehicles``, ``road.objects`` and the clearance; ``info["pedestrian_visible"]`` still
    counts a removed pedestrian that had become visible. So a long episode with injected
    pedestrians costs per step what its nearby road users cost. The env is registered without a ``TimeLimit``
    (``max_episode_steps=None``): ``duration`` alone decides truncation, whatever the
    ``policy_frequency``.
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 20}  # noqa: RUF012 (gymnasium's)
    config: dict[str, Any]
    observation_type: LaneChangeObservation
    action_type: SteeringAction
    observation_space: spaces.Dict
    action_space: spaces.Box
    road: TrafficRoad

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self._episode_started = False
        self._episode_ended = False
        self._episode_options: dict[str, Any] = {}  # reset(options=...)'s episode options (reset sets them)
        super().__init__(config=config, render_mode=render_mode)
        self._episode_started = False  # AbstractEnv.__init__ builds a scene; the user's reset() starts the episode
        if render_mode == "human" and self.config["offscreen_rendering"]:
            raise ValueError(
                "render_mode='human' with config['offscreen_rendering']=True shows nothing; "
                "use render_mode='rgb_array' for offscreen frames"
            )
        missing = _missing_display() if render_mode == "human" else None
        if missing is not None:
            warnings.warn(
                f"RmpcLaneChange-v0: render_mode='human' but {missing}: the viewer draws into SDL's "
                "offscreen window and nothing shows (as highway-env's own envs do here); use "
                "render_mode='rgb_array' for frames (for example to write a video)",
                stacklevel=2,
            )

    # ----------------------------------------------------------- configuration
    @classmethod
    def default_config(cls) -> dict:
        """See :func:`rmpc_env.config.default_config`."""
        return _default_config()

    def configure(self, config: dict | None) -> None:
        """Merge ``config`` into the current configuration and validate the result; it takes effect at
        the next ``reset()`` (the running episode keeps :attr:`episode_config`). Leaving
        ``scenario="commonroad"`` returns the keys its file set (:data:`~rmpc_env.config.COMMONROAD_KEYS`) to
        :meth:`default_config`'s values, except those ``config`` gives.

        :raises ValueError: unknown key or value out of range (the configuration is unchanged)
        """
        if config is not None and not isinstance(config, dict):
            raise ValueError(f"config must be a dict, got {type(config).__name__}")
        merged = dict(self.config)
        if config:
            merged.update(config)
        if self.config.get("scenario") == COMMONROAD_SCENARIO and merged.get("scenario") != COMMONROAD_SCENARIO:
            defaults = _default_config()  # the file's values leave with its scenario
            merged.update({key: defaults[key] for key in COMMONROAD_KEYS if key not in (config or {})})
        merged = validate_config(merged)
        given = sorted(set(config or {}) & set(COMMONROAD_KEYS))
        if merged["scenario"] == COMMONROAD_SCENARIO and given:
            raise ValueError(
                f"config key(s) {given} are set by the CommonRoad file with scenario={COMMONROAD_SCENARIO!r} "
                f"(config['commonroad_file']); remove them"
            )
        if merged["offscreen_rendering"] is None:
            merged["offscreen_rendering"] = self.render_mode != "human"
        self.config = merged

    def update_metadata(self, video_real_time_ratio: float = 1) -> None:
        """``render_fps`` = ``policy_frequency`` on this instance (AbstractEnv's writes the class attribute)."""
        self.metadata = {**type(self).metadata, "render_fps": int(video_real_time_ratio * self.config["policy_frequency"])}

    # ------------------------------------------------------------------ spaces
    def define_spaces(self) -> None:
        """Build the observation and action types from the configuration, and their spaces.

        Overridden because highway-env's factories know only highway-env's types. A space
        equal to the current one is kept (the same object across resets). ``AbstractEnv.reset``
        calls this twice per reset: the observation type (no episode state; its cached road-row
        template is keyed on the road geometry) and both spaces are rebuilt only when the
        configuration keys they depend on change (:meth:`_space_keys`); the action type is new at
        every call (it holds the episode's last action).
        """
        cfg = self.config
        observation_key, action_key = self._space_keys()
        if observation_key != getattr(self, "_observation_key", None) or self.observation_type is None:
            physical = {
                "objects_count": cfg["observation_objects"],
                "perception_range_m": cfg["perception_range"],
                "lanes_count": cfg["lanes_count"],
                "steering_angle_max_rad": cfg["steering_angle_max"],
            }
            if self._curved_road():
                physical["curved"] = True
            if cfg["observation_mode"] == "normalized":
                self.observation_type = NormalizedLaneChangeObservation(
                    self, lane_width_m=cfg["lane_width"], ego_lane_y_m=cfg["ego_lane"] * cfg["lane_width"], **physical
                )
            else:
                self.observation_type = LaneChangeObservation(self, **physical)
            observation_space = self.observation_type.space()
            if observation_space != self.observation_space:
                self.observation_space = observation_space
            self._observation_key = observation_key
        self.action_type = SteeringAction(
            self, command=cfg["action_type"], angle_max_rad=cfg["steering_angle_max"], rate_max_radps=cfg["steering_rate_max"]
        )
        if action_key != getattr(self, "_action_key", None) or self.action_space is None:
            action_space = self.action_type.space()
            if action_space != self.action_space:
                self.action_space = action_space
            self._action_key = action_key

    def _curved_road(self) -> bool:
        """Whether the road is curved (``road_curvature`` or a CommonRoad scene): the path frame and its observation key."""
        return self.config["road_curvature"] != 0.0 or self.config["scenario"] == COMMONROAD_SCENARIO

    def _space_keys(self) -> tuple[tuple, tuple]:
        """The configuration values that the observation type and space, and the action space, are built from."""
        cfg = self.config
        observation = (
            *(
                cfg[key]
                for key in (
                    "observation_mode", "observation_objects", "perception_range", "lanes_count", "steering_angle_max",
                    "lane_width", "ego_lane",
                )
            ),
            self._curved_road(),
        )  # fmt: skip
        return observation, (cfg["action_type"], cfg["steering_angle_max"], cfg["steering_rate_max"])

    # ------------------------------------------------------------------- reset
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode (highway-env's ``AbstractEnv.reset``).

        :param seed: seeds the env's ``np_random`` (scenario, stiffness, traffic)
        :param options: keys of :data:`rmpc_env.config.RESET_OPTIONS`: ``{"config": {...}}`` reconfigures
            before the reset (kept for the next episodes); ``scenario``, ``road_mu`` and ``scenario_params``
            replace the configured value for this episode only (:attr:`episode_config`, ``info["scenario"]``,
            ``info["road_mu"]``, ``info["control"]``), over a ``config`` given with them
        :raises ValueError: an unknown option key (naming the allowed ones) or a bad value (naming the key);
            the env is then unchanged
        :raises Exception: whatever a reset with a valid configuration raises; the env's attributes and
            its random generator (its state and its seed sequence's spawned children, which draw the sensor
            noise) are then put back as they were (the previous episode goes on)
        """
        # validated here because AbstractEnv.reset reseeds the RNG before it configures
        episode_options = validate_reset_options(options)
        if options and "config" in options:
            validate_config({**self.config, **options["config"]})
        configured = ((options or {}).get("config") or {}).get("scenario", self.config["scenario"])
        if "scenario" in episode_options and configured == COMMONROAD_SCENARIO:
            raise ValueError(
                f"reset options['scenario'] cannot replace scenario={COMMONROAD_SCENARIO!r} for one episode (its file "
                "sets speed, lanes and duration); reconfigure with options={'config': {'scenario': ...}}"
            )
        # a reset that fails after the reconfiguration leaves the env as it was: every attribute it
        # rebinds (config, spaces, road, plant, ...) and the generator's state are restored
        saved = dict(self.__dict__)
        generator = getattr(self, "_np_random", None)
        rng_state = generator.bit_generator.state if generator is not None else None
        spawned = _children_spawned(generator)  # the sensor noise's children (_create_sensors)
        self._episode_options = episode_options  # read by _reset, after AbstractEnv.reset has configured
        try:
            result = super().reset(seed=seed, options=options)
        except BaseException:
            self.__dict__.clear()
            self.__dict__.update(saved)
            if generator is not None:
                generator.bit_generator.state = rng_state
                if _children_spawned(generator) != spawned:
                    self._np_random = _with_children_spawned(generator, spawned)
            raise
        self._episode_ended = False
        self._ended_warned = False
        return result

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """One control period (highway-env's ``AbstractEnv.step``).

        A step after the episode ended (terminated or truncated) still simulates, as in
        gymnasium, but warns once per episode (as gymnasium's ``PassiveEnvChecker`` does):
        call ``reset()`` instead.
        """
        if self._episode_ended and not self._ended_warned:
            self._ended_warned = True
            warnings.warn(
                "RmpcLaneChange-v0: step() called after the episode ended (terminated or truncated); "
                "the simulation goes on but is no longer an episode of the env: call reset()",
                stacklevel=2,
            )
        obs, reward, terminated, truncated, info = super().step(action)
        if terminated or truncated:
            self._episode_ended = True
        return obs, reward, terminated, truncated, info

    # ------------------------------------------------------------------- scene
    def physical_observation(self) -> dict[str, np.ndarray]:
        """The true physical observation of the current scene, whatever ``observation_mode`` and sensors.

        The ``"physical"`` table of the class docstring (fresh float32 arrays): what the env
        returns with ``observation_mode="physical"`` and exact sensors (the default), for measurements
        (the benchmark's metrics) and components that read SI units next to a policy acting on the
        normalized one. With ``sensor_noise`` or ``sensor_delay_s`` the observation is the measurement
        of it (:meth:`measured`); this stays the true scene.
        """
        return self.observation_type.physical()

    @property
    def episode_config(self) -> MappingProxyType[str, Any]:
        """The configuration of the running episode (read-only): ``config`` as the last ``reset()`` validated it,
        with that reset's episode options (``scenario``, ``road_mu``, ``scenario_params``; see :meth:`reset`)."""
        return MappingProxyType(self._episode_config)

    @property
    def steering_limits(self) -> SteeringLimits:
        """The actuator limits of the episode."""
        cfg = self._episode_config
        return SteeringLimits(cfg["steering_angle_max"], cfg["steering_rate_max"])

    @property
    def lane_centres(self) -> list[float]:
        """``y`` of each lane centre of the episode's road (m)."""
        w = self._episode_config["lane_width"]
        return [i * w for i in range(self._episode_config["lanes_count"])]

    @property
    def road_edges(self) -> tuple[float, float]:
        """``(y_min, y_max)`` of the episode's road (m)."""
        w = self._episode_config["lane_width"]
        return -0.5 * w, (self._episode_config["lanes_count"] - 0.5) * w

    @property
    def target_lane_y(self) -> float:
        """Centre ``y`` of the episode's V2X target lane (m)."""
        return self._episode_config["target_lane"] * self._episode_config["lane_width"]

    def _reset(self) -> None:
        """Draw the scenario and the stiffness schedule, build the road and its users."""
        self._episode_started = True  # the scene exists from here on (inject_pedestrian may add to it)
        # the episode's settings (the config with this reset's episode options): what configure() or an
        # in-place edit of config changes later waits for the next reset
        self._episode_config = cfg = validate_config({**self.config, **self._episode_options})
        rng = self.np_random
        self.scene: CommonRoadScene | None = None
        self.path_frame: PathFrame | None = None
        self.goal_reached = False
        name = cfg["scenario"]
        if name == COMMONROAD_SCENARIO:  # the recorded scene; the V2X warning and pedestrian of normal / unexpected
            self.scene = load_scene(cfg["commonroad_file"], cfg["commonroad_target_lane"])
            self.path_frame = PathFrame(self.scene.path, cfg["ego_lane"] * cfg["lane_width"])
            name = "unexpected" if cfg["commonroad_pedestrian"] else "normal"
        elif cfg["road_curvature"] != 0.0:  # a synthetic curved road: an arc along the ego lane's centre
            self.path_frame = PathFrame(ArcPath(cfg["road_curvature"]), cfg["ego_lane"] * cfg["lane_width"])
        self.ego_speed_control = ego_speed_control(cfg["ego_speed_control"], cfg["scenario"])
        """The episode's longitudinal speed control, ``"constant"`` or ``"idm"`` (:mod:`rmpc_env.longitudinal`)."""
        self.scenario: ScenarioParams = scenario_params(
            name, rng, cfg["randomize_scenario"], cfg["scenario_params"], speed_mps=cfg["speed"]
        )
        self.nominal_params = VehicleParams()
        self.stiffness = StiffnessSchedule.sample(
            cfg["stiffness_mode"],
            cfg["kappa"],
            rng,
            factors=cfg["stiffness_factors"],
            variation_hz=cfg["stiffness_variation_hz"],
            nominal=self.nominal_params,
        )
        self.control_settings = ControlSettings.from_config(cfg)  # info["control"]: in effect until the next reset
        self._frames_per_step = cfg["simulation_frequency"] // cfg["policy_frequency"]
        self._frame_dt = 1.0 / cfg["simulation_frequency"]
        self._max_frames = round(cfg["duration"] * cfg["simulation_frequency"])
        self.time = 0.0
        self.v2x_warning = False
        self.warning_started_s: float | None = None
        self.lane_change_completed = False
        self._completion_this_step = False
        self.pedestrians: list[Pedestrian] = []
        self._removed_pedestrian_visible = False
        self._create_road()
        self._create_vehicles()
        # the adhesion estimate of the V2X message, drawn only with an error (so the default
        # episodes of a seed are those without the estimate)
        error = cfg["road_mu_estimate_error"]
        self.road_mu_estimate = cfg["road_mu"] * (1.0 + (float(rng.uniform(-error, error)) if error > 0.0 else 0.0))
        self._update_warning()
        self._create_sensors()
        self._step_info = self._actuator_info(0.0, False, self.plant.state_tuple[5], 0.0)
        self._min_distance = self._clearance()
        self._update_goal()
        self._last_rewards = dict.fromkeys(REWARD_TERMS, 0.0)

    def _create_sensors(self) -> None:
        """The episode's sensor model and actuator FIFO (:mod:`rmpc_env.sensors`). The noise generator is a
        child of ``np_random``'s seed sequence, spawned only with noise: ``np_random``'s stream is untouched."""
        settings = self.control_settings
        noise = settings.sensor_noise
        rng = None
        if noise.active:
            seed_seq = getattr(self.np_random.bit_generator, "seed_seq", None)
            if not isinstance(seed_seq, np.random.SeedSequence):
                raise ValueError(
                    "sensor_noise needs env.np_random to be a numpy Generator built from a SeedSequence "
                    f"(gymnasium's seeding), got a {type(self.np_random.bit_generator).__name__} without one"
                )
            rng = np.random.default_rng(seed_seq.spawn(1)[0])
        self.sensors = SensorModel(
            noise, settings.sensor_delay_steps, settings.control_period_s, self.observation_type.bounds, rng
        )
        self.actuator_delay = ActuatorDelay(settings.actuator_delay_steps)

    def measured(self, true_obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """What the sensors report of the physical observation ``true_obs`` of this step: ``true_obs`` itself
        with exact sensors (the default), else its noisy, delayed measurement (:mod:`rmpc_env.sensors`)."""
        sensors = getattr(self, "sensors", None)
        if sensors is None or not sensors.active:
            return true_obs
        return sensors.measure(true_obs, self.steps)

    @property
    def _road_x_range(self) -> tuple[float, float]:
        """``(x_start, x_end)`` of the road's lanes (m)."""
        cfg = self._episode_config
        return -_ROAD_BEHIND_M, cfg["speed"] * cfg["duration"] + 1000.0

    def _create_road(self) -> None:
        """A straight road of ``lanes_count`` lanes along ``+x`` (highway-env ``Road``)."""
        cfg = self._episode_config
        length = _ROAD_BEHIND_M + cfg["speed"] * cfg["duration"] + 1000.0
        # the lanes' speed limit (IDM target speeds are clipped to it): 30 m/s at the scenarios' 15 m/s,
        # keeping its difference to the ego's speed as the traffic's speeds do (rmpc_env.scenarios, "Speed")
        speed_limit = _SPEED_LIMIT_MPS + (cfg["speed"] - SCENARIO_SPEED_MPS)
        network = StraightRoadNetwork(
            cfg["lanes_count"], cfg["lane_width"], x_start=-_ROAD_BEHIND_M, length=length, speed_limit=speed_limit
        )
        self.road = TrafficRoad(
            network=network,
            np_random=self.np_random,
            record_history=cfg["show_trajectories"],
            neighbour_vehicles_connected_lanes=cfg["neighbour_vehicles_connected_lanes"],
        )

    def _create_vehicles(self) -> None:
        """The ego, the scenario actors and the background IDM traffic."""
        cfg, sp, rng, road = self.episode_config, self.scenario, self.np_random, self.road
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
            servo_time_constant_s=cfg["steering_servo_time_constant_s"],
        )
        plant.set_stiffness(*self.stiffness.at(0.0))
        if self.scene is not None:
            plant.reset(np.array([0.0, self.scene.ego_y_m, self.scene.ego_psi_rad, 0.0, 0.0, 0.0]))
        else:
            plant.reset(np.array([0.0, y_ego, 0.0, 0.0, 0.0, 0.0]))
        self.plant = plant
        ego = self.action_type.vehicle_class(road, plant, command_mode=cfg["action_type"])
        ego.path_frame = self.path_frame
        if self.ego_speed_control == "idm":
            ego.target_speed = cfg["speed"]  # the IDM's desired speed
            ego.speed_control = IDMSpeedControl(cfg["speed"], cfg["road_mu"], self._frame_dt)
        road.vehicles.append(ego)
        self.controlled_vehicles = [ego]
        if self.scene is not None:
            self._create_recorded_traffic(ego)
            return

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
            self._inject_scenario_pedestrian()

        self._create_background_traffic(rng, ego)

    def _inject_scenario_pedestrian(self) -> None:
        """The ``unexpected`` scenario's pedestrian: hidden until it emerges, then crossing from the target lane's side."""
        sp = self.scenario
        self.inject_pedestrian(
            x=self._episode_config["speed"] * (sp.pedestrian_emerges_s + sp.pedestrian_time_to_ego_s),
            side="target",
            speed_mps=sp.pedestrian_speed_mps,
            start_time_s=sp.pedestrian_emerges_s,
            walk_m=sp.pedestrian_walk_m,
            pause_s=sp.pedestrian_pause_s,
            after=sp.pedestrian_after,
            edge_offset_m=sp.pedestrian_edge_offset_m,
        )

    def _create_recorded_traffic(self, ego: EgoVehicle) -> None:
        """A CommonRoad scene's road users (replayed, then IDM) and, with ``commonroad_pedestrian``, the
        ``unexpected`` scenario's pedestrian; no forward obstacle and no background traffic."""
        assert self.scene is not None
        self.obstacle = None
        self.fast_vehicle = None
        for track in self.scene.tracks:
            self.road.vehicles.append(ReplayedVehicle(self.road, track))
        if self.scenario.pedestrian:
            self._inject_scenario_pedestrian()

    def _clearance(self) -> float:
        """The ego's clearance (m): on the true (world) shapes on a curved road."""
        return clearance(self.road, self.vehicle, self.path_frame)

    def _update_goal(self) -> None:
        """A CommonRoad scene: whether the ego's centre is in the goal region in its time interval (sticky)."""
        if self.scene is None or self.goal_reached:
            return
        assert self.path_frame is not None
        x, y, psi = self.plant.state_tuple[:3]
        world = self.path_frame.to_world(x, y, psi)
        self.goal_reached = self.scene.goal.contains(self.time, (world[0], world[1]), self.plant.speed_mps)

    def _create_background_traffic(self, rng: np.random.Generator, ego: EgoVehicle) -> None:
        """``vehicles_count`` IDM vehicles: alternately in the other lanes near the ego, and
        in the target lane ahead of the scene (faster than the ego, driving away). Their speeds
        are written for 15 m/s and keep their difference to the ego's speed (``dv``)."""
        cfg, sp, road = self._episode_config, self.scenario, self.road
        dv = cfg["speed"] - SCENARIO_SPEED_MPS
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
                speed = float(rng.uniform(14.0 + dv, 18.0 + dv))
            elif k % 2 == 0:  # two-lane road: follow the ego in its lane
                lane = cfg["ego_lane"]
                x = next_x_behind
                next_x_behind = x - float(rng.uniform(25.0, 40.0))
                speed = cfg["speed"]
            else:
                lane = cfg["target_lane"]
                x = next_x_ahead
                next_x_ahead = x + float(rng.uniform(30.0, 50.0))
                speed = float(rng.uniform(20.0 + dv, 25.0 + dv))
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
        :param speed_mps: walking speed (m/s), in [0.1, 5]
        :param start_time_s: env time when it starts walking (s), in [0, 600]; ``None`` = now
        :param walk_m: distance walked into the road (m), in [0, 30]
        :param pause_s: time standing before walking back (s), in [0, 600]
        :param after: ``"return"`` (walks back out) or ``"stop"`` (stays on the road)
        :param visible_from_s: env time from which it is observable; ``None`` = ``start_time_s``
            (hidden in a blind spot until it starts walking)
        :param edge_offset_m: start distance outside the road edge (m), in [0, 10]
        :return: the pedestrian (in ``env.unwrapped.road.vehicles``)
        :raises ValueError: before the first ``reset()`` (its road would be replaced by the
            reset's), ``x`` outside the road, or an argument out of its range (the ranges of
            :data:`rmpc_env.scenarios.FIELD_RANGES` for the scenario's pedestrian)
        """
        if not self._episode_started:
            raise ValueError(
                "inject_pedestrian needs an episode: call reset() first (reset() builds a new road, "
                "a pedestrian added before it would be dropped)"
            )
        if side == "target":
            side = "min" if self._episode_config["target_lane"] < self._episode_config["ego_lane"] else "max"
        if side not in ("min", "max"):
            raise ValueError(f"side must be 'min', 'max' or 'target', got {side!r}")
        start_time_s = self.time if start_time_s is None else start_time_s
        for name, value, (lo, hi) in (
            ("x", x, self._road_x_range),
            ("speed_mps", speed_mps, FIELD_RANGES["pedestrian_speed_mps"]),
            ("start_time_s", start_time_s, FIELD_RANGES["pedestrian_start_time_s"]),
            ("walk_m", walk_m, FIELD_RANGES["pedestrian_walk_m"]),
            ("pause_s", pause_s, FIELD_RANGES["pedestrian_pause_s"]),
            ("edge_offset_m", edge_offset_m, FIELD_RANGES["pedestrian_edge_offset_m"]),
        ):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float, np.floating, np.integer))
                or not (math.isfinite(value) and lo <= value <= hi)
            ):
                raise ValueError(f"inject_pedestrian: {name} must be a number in [{lo}, {hi}], got {value!r}")
        if after not in PEDESTRIAN_AFTER:
            raise ValueError(f"inject_pedestrian: after must be one of {PEDESTRIAN_AFTER}, got {after!r}")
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
    def _simulate(self, action: Any = None) -> None:
        """Hold the command for one control period: ``simulation_frequency / policy_frequency``
        traffic frames, each integrating the ego plant with RK4 at ``plant_frequency``.

        :param action: the agent's action (``None``: a zero command)
        :raises ValueError: NaN/inf or a wrong shape (from :meth:`SteeringAction.act`)
        """
        # AbstractEnv.step has added 1/policy_frequency to self.time: the env time is
        # steps * frame_dt (so a rejected action also leaves the env unchanged)
        self.time = self.steps * self._frame_dt
        action = 0.0 if action is None else action
        if self.actuator_delay.steps:
            SteeringAction.normalized(action)  # a bad action is refused now, not when it would act
            action = self.actuator_delay.push(action)
        self.action_type.act(action)
        ego: EgoVehicle = self.vehicle
        ego.reset_actuator_log()
        delta_before = self.plant.state_tuple[5]
        min_distance = math.inf
        time_varying = self.stiffness.time_varying
        self._completion_this_step = False
        for frame in range(self._frames_per_step):
            if time_varying:
                self.plant.set_stiffness(*self.stiffness.at(self.time))
            self.road.act()
            self.road.step(self._frame_dt)
            self.steps += 1
            self.time = self.steps * self._frame_dt  # not AbstractEnv.step's running sum of 1/policy_frequency
            self._update_warning()
            min_distance = min(min_distance, self._clearance())
            if frame < self._frames_per_step - 1:
                self._automatic_rendering()
        self.enable_auto_render = False
        if time_varying:
            self.plant.set_stiffness(*self.stiffness.at(self.time))
        self._prune_road_users()
        self._min_distance = min_distance
        rate_applied = (self.plant.state_tuple[5] - delta_before) * self._episode_config["policy_frequency"]
        self._step_info = self._actuator_info(
            self.action_type.last_command, self.action_type.last_clipped, delta_before, rate_applied
        )
        self._update_completion()
        self._update_goal()

    def _prune_road_users(self) -> None:
        """Remove the road users behind the ego that can no longer interact with it (see the class docstring)."""
        cfg = self._episode_config
        # a braking ego can be caught up by any road user faster than its lowest speed
        ego_speed = cfg["speed"] if self.ego_speed_control == "constant" else MIN_SPEED_MPS
        removed = prune_behind(self.road, self.vehicle, ego_speed, max(_PRUNE_BEHIND_M, cfg["perception_range"]))
        if removed and self.pedestrians:
            gone = {id(u) for u in removed}
            self._removed_pedestrian_visible = self._removed_pedestrian_visible or any(
                p.visible for p in self.pedestrians if id(p) in gone
            )
            self.pedestrians = [p for p in self.pedestrians if id(p) not in gone]

    def _actuator_info(self, command: float, action_clipped: bool, delta_start: float, rate_applied: float) -> dict[str, Any]:
        """The actuator entries of ``info`` for one control period (see the class docstring, Info).

        :param command: physical command after clipping the action (rad/s or rad)
        :param action_clipped: the action was outside ``[-1, 1]``
        :param delta_start: steering angle ``delta(k)`` at the start of the period (rad)
        :param rate_applied: mean applied steering rate over the period (rad/s)
        """
        cfg, ego = self._episode_config, self.vehicle
        Ts = 1.0 / cfg["policy_frequency"]
        rate_max, angle_max = cfg["steering_rate_max"], cfg["steering_angle_max"]
        command = float(command)
        rate_mode = cfg["action_type"] == "steering_rate"
        if rate_mode:
            rate_cmd, angle_cmd = command, delta_start + command * Ts
        else:
            rate_cmd, angle_cmd = (command - delta_start) / Ts, command
        return {
            "steering_cmd": command,
            "steering_angle_cmd": float(angle_cmd),
            "steering_rate_cmd": float(rate_cmd),
            "steering_rate_applied": float(rate_applied),
            "action_clipped": bool(action_clipped),
            # what the command asked for over the period; an action beyond [-1, 1] asked for
            # more than the limit of the commanded quantity
            "rate_limited": abs(rate_cmd) > rate_max or (rate_mode and bool(action_clipped)),
            "angle_limited": abs(angle_cmd) > angle_max or (not rate_mode and bool(action_clipped)),
            "servo_rate_saturated": bool(ego.servo_rate_saturated),
            "servo_angle_saturated": bool(ego.servo_angle_saturated),
        }

    def _update_warning(self) -> None:
        if not self.v2x_warning and self.time >= self.scenario.warning_time_s - 1e-9:
            self.v2x_warning = True
            self.warning_started_s = self.scenario.warning_time_s

    def _update_completion(self) -> None:
        if self.lane_change_completed or not self.v2x_warning:
            return
        _x, y, psi = self.plant.state_tuple[:3]
        tolerance_m = self._episode_config["lane_change_tolerance_m"]
        if abs(y - self.target_lane_y) <= tolerance_m and abs(psi) <= _COMPLETION_HEADING_RAD:
            self.lane_change_completed = True
            self._completion_this_step = True

    # ------------------------------------------------------------------ reward
    def _rewards(self, action: Any = None) -> dict[str, float]:
        """The reward terms of :data:`rmpc_env.spec.REWARD_TERMS` for the last step, each in [0, 1].

        On a collision (or off-road) step only ``collision`` (or ``offroad``) is non-zero.

        :param action: unused: the clipped action is the action type's
        """
        crashed, offroad = bool(self.vehicle.crashed), self._offroad()
        if crashed or offroad:
            return {**dict.fromkeys(REWARD_TERMS, 0.0), "collision": float(crashed), "offroad": float(offroad and not crashed)}
        cfg = self._episode_config
        _x, y, psi = self.plant.state_tuple[:3]
        y_ref = self.target_lane_y if self.v2x_warning else cfg["ego_lane"] * cfg["lane_width"]
        a, a_prev = self.action_type.last_action, self.action_type.previous_action
        steering = a * a if self.action_type.command == "steering_rate" else 0.25 * (a - a_prev) ** 2
        return {
            "lane": 1.0 - min(abs(y - y_ref) / cfg["lane_width"], 1.0),
            "heading": 1.0 - min(abs(psi) / _HEADING_SCALE_RAD, 1.0),
            "steering": steering,
            "completion": 1.0 if self._completion_this_step else 0.0,
            "collision": 0.0,
            "offroad": 0.0,
        }

    def _reward(self, action: Any = None) -> float:
        """``sum(config[f"{term}_reward"] * value)`` over :meth:`_rewards` (in ``info["rewards"]``)."""
        terms = self._rewards(action)
        self._last_rewards = terms
        return float(sum(self._episode_config[f"{name}_reward"] * value for name, value in terms.items()))

    # ---------------------------------------------------------- episode end
    def _offroad(self) -> bool:
        """Whether the ego's centre is outside ``[y_min, y_max]``."""
        y_min, y_max = self.road_edges
        y = self.plant.state_tuple[1]
        return y < y_min or y > y_max

    def _is_success(self) -> bool:
        """The lane change is completed (a CommonRoad scene: its goal region is reached) and the ego has
        neither crashed nor left the road."""
        done = self.goal_reached if self.scene is not None else self.lane_change_completed
        return bool(done and not self.vehicle.crashed and not self._offroad())

    def _is_terminated(self) -> bool:
        """The ego crashed or left the road."""
        return bool(self.vehicle.crashed or self._offroad())

    def _is_truncated(self) -> bool:
        """``duration`` seconds have passed."""
        return self.steps >= self._max_frames

    def _info(self, obs: dict, action: Any = None) -> dict[str, Any]:
        """The ``info`` dict of the class docstring (``action`` is unused)."""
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
            "pedestrian_visible": self._removed_pedestrian_visible or any(p.visible for p in self.pedestrians),
            **self._step_info,
            "steering_angle": float(self.plant.state_tuple[5]),
            "lane_change_completed": bool(self.lane_change_completed),
            "min_distance_m": float(self._min_distance),
            "lateral_acceleration_mps2": float(self.plant.lateral_acceleration()),
            "ego_speed_mps": float(self.plant.speed_mps),
            "longitudinal_acceleration_mps2": float(self.plant.longitudinal_acceleration_mps2),
            "scenario": self._episode_config["scenario"],
            "rewards": dict(self._last_rewards),
            "is_success": self._is_success(),
            **({"goal_reached": bool(self.goal_reached)} if self.scene is not None else {}),
            CONTROL_INFO_KEY: self.control_settings,
        }
        return info


def control_settings(config: dict[str, Any]) -> ControlSettings:
    """``info["control"]`` of an episode of the env configuration ``config`` (see the env's Info section).

    :raises ValueError: a value of ``config`` outside the settings' ranges (naming the key)
    """
    return ControlSettings.from_config(config)


def _children_spawned(generator: np.random.Generator | None) -> int | None:
    """``n_children_spawned`` of ``generator``'s seed sequence (``None``: none)."""
    seed_seq = getattr(getattr(generator, "bit_generator", None), "seed_seq", None)
    return seed_seq.n_children_spawned if isinstance(seed_seq, np.random.SeedSequence) else None


def _with_children_spawned(generator: np.random.Generator, spawned: int | None) -> np.random.Generator:
    """A generator in ``generator``'s state whose seed sequence has spawned ``spawned`` children: the counter
    is no part of ``bit_generator.state`` and cannot be set on the sequence itself, so the sequence is rebuilt."""
    bit_generator = generator.bit_generator
    seed_seq = bit_generator.seed_seq
    if not isinstance(seed_seq, np.random.SeedSequence):
        return generator
    rebuilt = np.random.SeedSequence(
        seed_seq.entropy, spawn_key=seed_seq.spawn_key, pool_size=seed_seq.pool_size, n_children_spawned=spawned or 0
    )
    fresh = type(bit_generator)(rebuilt)
    fresh.state = bit_generator.state
    return np.random.Generator(fresh)
