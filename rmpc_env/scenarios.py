"""The paper's three scenarios as parameter sets (Section "Problem formulation").

========== ====================================================================
scenario   what happens
========== ====================================================================
normal     a stopped obstacle (broken-down car) ahead in the ego lane; a V2X
           warning at ``warning_time_s`` asks for a lane change to the target lane
aggressive as normal, plus a fast human vehicle in the target lane that starts
           behind the ego and passes it during the lane change; by default it does
           not yield to the ego (it ignores the ego in its IDM car-following), so
           the ego must let it pass first
unexpected as normal, plus a pedestrian hidden in a blind spot just outside the road
           edge on the target-lane side, between the ego and the obstacle; it
           emerges (becomes observable) ``pedestrian_delay_after_warning_s``
           after the warning, while the ego is changing lanes, walks
           ``pedestrian_walk_m`` into the target lane, waits ``pedestrian_pause_s``
           and walks back (or stays, ``pedestrian_after="stop"``)
========== ====================================================================

All scenarios are solvable by steering alone at constant ego speed on roads with
``mu`` down to 0.3: with the defaults the obstacle is ~89 m ahead at the warning
(a 4 s quintic lane change needs ~60 m and ~1.4 m/s^2 of lateral acceleration,
``mu g`` = 2.9 m/s^2 at ``mu`` = 0.3); in ``aggressive`` a 4 s lane change that starts
between ~2.3 s and ~4.3 s misses both the fast car and the obstacle (over the whole
randomization range the fast car has passed the ego at least 1.3 s before the ego must
have left the obstacle's lane); in
``unexpected`` see below.

``unexpected`` timing. The ego *is changing lanes* at time ``t`` when its centre is more
than 0.5 m from its start-lane centre and more than ``lane_change_tolerance_m`` (0.5 m)
from the target-lane centre. The pedestrian *enters the road* when its centre crosses the
road edge. With the ``offline`` policy (APF planner + RMPC) the ego is changing lanes from
1.15 s (``mu`` = 1, 0.5; 1.3 s at ``mu`` = 0.3) to 2.4 s (2.75 s) after the warning
(quintic of 3.5 s, 3.96 s at ``mu`` = 0.3). Over the whole randomization range the
pedestrian emerges 1.45-1.65 s after the warning (>= 0.15 s into the lane change) and
enters the road ``edge_offset / speed`` = 0.28-0.42 s later, <= 2.07 s after the warning
(>= 0.33 s before the ego would be in its target lane without replanning), so the planner
replans in the middle of the manoeuvre (tested in ``tests/test_unexpected_timing.py``).
It stops 1.0-2.0 m inside the road (its near side <= 2.4 m inside; the ego at the
target-lane centre would hit it) ``pedestrian_time_to_ego_s`` = 2.5-3 s ahead of the ego.
Avoidable by steering: at emergence the ego is ~1.9-3 m from the target-lane centre
moving towards it at <= 2.1 m/s; it stops that lateral motion within
``v^2 / (2 mu g)`` <= 0.23 m (``mu`` = 1) to 0.61 m (``mu`` = 0.3) plus 0.2 m for a
0.1 s reaction, and passes the pedestrian with its centre >= 1.35 m from the target-lane
centre (margins 0.1-0.35 m at the extremes of the range); the obstacle (120-135 m) is
>= 35 m beyond the pedestrian (at most 84.75 m), room to finish the lane change.
:data:`AFTER_LANE_CHANGE` gives the alternative timing (the pedestrian emerges at 5.5 s,
4 s before the ego reaches it, after the lane change is complete).

Speed. The defaults and ranges above are written for the paper's ego speed of 15 m/s
(:data:`SCENARIO_SPEED_MPS`). At another ego speed ``v`` (the env's ``speed``) the scenario
keeps its timing in seconds: :func:`scenario_params` scales the obstacle distance by
``v / 15`` (:data:`DISTANCE_FIELDS`: the same time to reach the obstacle) and shifts the
fast car's speed by ``v - 15`` (:data:`RELATIVE_SPEED_FIELDS`: the same closing speed, so
with the unchanged gap it passes the ego at the same time); the pedestrian stands at the
ego's time-to-reach already (``x = v * (t_e + pedestrian_time_to_ego_s)``) and the warning,
emergence and walk are times. So every margin above, in seconds, holds at every speed; the
lateral motions of a lane change of a given duration, and their lateral acceleration, do not
depend on ``v``. Overrides are taken as given (metres, m/s), not scaled. The env's speed
range is 1-40 m/s; the scenarios are checked for solvability at 10-30 m/s
(``tests/test_scenarios.py``); above 31 m/s the fast car's upper speed exceeds
highway-env's 40 m/s limit.

With ``randomize_scenario=True`` the env draws the fields listed in
:data:`RANDOMIZATION_RANGES` uniformly from their ranges with its seeded ``np_random``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from numbers import Real
from typing import Any

import numpy as np

from rmpc_env.model import DEFAULT_SPEED_MPS
from rmpc_env.spec import SCENARIOS

__all__ = [
    "AFTER_LANE_CHANGE",
    "DEFAULTS",
    "DISTANCE_FIELDS",
    "FIELD_RANGES",
    "PEDESTRIAN_AFTER",
    "PEDESTRIAN_TIMINGS",
    "RANDOMIZATION_RANGES",
    "RELATIVE_SPEED_FIELDS",
    "SCENARIOS",
    "SCENARIO_SPEED_MPS",
    "ScenarioParams",
    "at_speed",
    "check_scenario_overrides",
    "scenario_params",
]


@dataclass(frozen=True)
class ScenarioParams:
    """Parameters of one scenario instance (SI units).

    Longitudinal positions are relative to the ego's start ``x = 0``.

    :param obstacle_distance_m: centre of the forward obstacle ahead of the ego start (m)
    :param obstacle_speed_mps: 0 = stopped static obstacle (kind 3); > 0 = a slow vehicle
        (kind 1) driving at this constant speed
    :param obstacle_length_m: obstacle length (m)
    :param obstacle_width_m: obstacle width (m)
    :param warning_time_s: time of the V2X warning (s)
    :param fast_vehicle: add the fast human vehicle in the target lane
    :param fast_vehicle_gap_m: how far behind the ego it starts (m, centre to centre)
    :param fast_vehicle_speed_mps: its initial and desired speed (m/s)
    :param fast_vehicle_yields: if False, it ignores the ego in its IDM car-following
    :param pedestrian: add the hidden crossing pedestrian
    :param pedestrian_timing: when it emerges (becomes observable) and starts walking:
        ``"after_warning"`` at ``warning_time_s + pedestrian_delay_after_warning_s``
        (during the lane change); ``"absolute"`` at ``pedestrian_start_time_s`` (the
        alternative timing, after the lane change: :data:`AFTER_LANE_CHANGE`)
    :param pedestrian_delay_after_warning_s: emergence time after the warning (s), for
        ``pedestrian_timing="after_warning"``
    :param pedestrian_start_time_s: emergence time (s), for ``pedestrian_timing="absolute"``
    :param pedestrian_time_to_ego_s: ego time-to-reach at emergence ``t_e``: the pedestrian
        stands at ``x = speed * (t_e + pedestrian_time_to_ego_s)`` (s)
    :param pedestrian_speed_mps: walking speed (m/s)
    :param pedestrian_walk_m: distance walked towards the road centre (m)
    :param pedestrian_pause_s: time standing still after the walk (s)
    :param pedestrian_after: ``"return"`` (walks back to its start) or ``"stop"`` (stays)
    :param pedestrian_edge_offset_m: start distance outside the road edge (m)
    """

    obstacle_distance_m: float = 100.0
    obstacle_speed_mps: float = 0.0
    obstacle_length_m: float = 4.5
    obstacle_width_m: float = 2.0
    warning_time_s: float = 0.75
    fast_vehicle: bool = False
    fast_vehicle_gap_m: float = 30.0
    fast_vehicle_speed_mps: float = 24.0
    fast_vehicle_yields: bool = False
    pedestrian: bool = False
    pedestrian_timing: str = "after_warning"
    pedestrian_delay_after_warning_s: float = 1.55
    pedestrian_start_time_s: float = 5.5
    pedestrian_time_to_ego_s: float = 2.75
    pedestrian_speed_mps: float = 1.5
    pedestrian_walk_m: float = 2.0
    pedestrian_pause_s: float = 2.0
    pedestrian_after: str = "return"
    pedestrian_edge_offset_m: float = 0.5

    @property
    def pedestrian_emerges_s(self) -> float:
        """Env time at which the pedestrian emerges and starts walking (s)."""
        if self.pedestrian_timing == "after_warning":
            return self.warning_time_s + self.pedestrian_delay_after_warning_s
        return self.pedestrian_start_time_s


DEFAULTS: dict[str, ScenarioParams] = {
    "normal": ScenarioParams(),
    "aggressive": ScenarioParams(fast_vehicle=True),
    "unexpected": ScenarioParams(pedestrian=True, obstacle_distance_m=127.5),
}
"""Default parameters of each scenario."""

AFTER_LANE_CHANGE: dict[str, Any] = {
    "pedestrian_timing": "absolute",
    "pedestrian_start_time_s": 5.5,
    "pedestrian_time_to_ego_s": 4.0,
    "pedestrian_walk_m": 3.0,
    "pedestrian_edge_offset_m": 1.5,
    "obstacle_distance_m": 100.0,
}
"""``scenario_params`` overrides for the alternative ``unexpected`` timing: the pedestrian
emerges at 5.5 s, 4 s before the ego reaches it, 1.1-2.5 s after the lane change is
complete (beyond the obstacle). Overrides replace random draws: with
``randomize_scenario=True`` this timing is fixed."""

_COMMON_RANGES = {
    "obstacle_distance_m": (90.0, 110.0),
    "warning_time_s": (0.5, 1.0),
}
RANDOMIZATION_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "normal": dict(_COMMON_RANGES),
    # the fast car must clear the ego >= 1.3 s before the ego must be out of the obstacle's lane
    "aggressive": {
        **_COMMON_RANGES,
        "obstacle_distance_m": (100.0, 115.0),
        "fast_vehicle_gap_m": (20.0, 35.0),
        "fast_vehicle_speed_mps": (23.0, 25.0),
    },
    # the pedestrian emerges and enters the road during the lane change (module docstring)
    "unexpected": {
        **_COMMON_RANGES,
        "obstacle_distance_m": (120.0, 135.0),
        "pedestrian_delay_after_warning_s": (1.45, 1.65),
        "pedestrian_time_to_ego_s": (2.5, 3.0),
        "pedestrian_speed_mps": (1.2, 1.8),
        "pedestrian_walk_m": (1.5, 2.5),
    },
}
"""Uniform ranges drawn with ``randomize_scenario=True`` (other fields keep their values)."""

FIELD_RANGES: dict[str, tuple[float, float]] = {
    "obstacle_distance_m": (10.0, 1000.0),
    "obstacle_speed_mps": (0.0, 40.0),
    "obstacle_length_m": (0.5, 20.0),
    "obstacle_width_m": (0.3, 4.0),
    "warning_time_s": (0.0, 600.0),
    "fast_vehicle_gap_m": (-200.0, 200.0),
    "fast_vehicle_speed_mps": (0.0, 40.0),
    "pedestrian_delay_after_warning_s": (0.0, 600.0),
    "pedestrian_start_time_s": (0.0, 600.0),
    "pedestrian_time_to_ego_s": (0.0, 60.0),
    "pedestrian_speed_mps": (0.1, 5.0),
    "pedestrian_walk_m": (0.0, 30.0),
    "pedestrian_pause_s": (0.0, 600.0),
    "pedestrian_edge_offset_m": (0.0, 10.0),
}
"""Allowed closed range of every numeric field, for user overrides and for
:meth:`rmpc_env.env.RmpcLaneChangeEnv.inject_pedestrian` (the ``pedestrian_*`` ranges)."""

SCENARIO_SPEED_MPS: float = DEFAULT_SPEED_MPS
"""Ego speed (m/s) the defaults and randomization ranges are written for (the paper's 15 m/s)."""

DISTANCE_FIELDS: tuple[str, ...] = ("obstacle_distance_m",)
"""Fields (m) scaled by ``speed / SCENARIO_SPEED_MPS``: distances the ego covers at its own speed."""

RELATIVE_SPEED_FIELDS: tuple[str, ...] = ("fast_vehicle_speed_mps",)
"""Fields (m/s) shifted by ``speed - SCENARIO_SPEED_MPS``: speeds that keep their difference to the ego's."""

_BOOL_FIELDS = ("fast_vehicle", "fast_vehicle_yields", "pedestrian")
PEDESTRIAN_AFTER = ("return", "stop")
"""What a pedestrian does after its pause: walk back out, or stay on the road."""
PEDESTRIAN_TIMINGS = ("after_warning", "absolute")
"""How the pedestrian's emergence time is given (:attr:`ScenarioParams.pedestrian_timing`)."""


def check_scenario_overrides(overrides: dict[str, Any]) -> None:
    """Validate user overrides of :class:`ScenarioParams` fields (numbers, numpy's included,
    are stored back as ``float``).

    :raises ValueError: unknown field or value out of its allowed range
    """
    names = {f.name for f in dataclasses.fields(ScenarioParams)}
    for key, value in overrides.items():
        if key not in names:
            raise ValueError(f"unknown scenario_params key {key!r}; allowed: {sorted(names)}")
        if key in _BOOL_FIELDS:
            if not isinstance(value, bool):
                raise ValueError(f"scenario_params[{key!r}] must be True or False, got {value!r}")
        elif key == "pedestrian_timing":
            if value not in PEDESTRIAN_TIMINGS:
                raise ValueError(f"scenario_params['pedestrian_timing'] must be one of {PEDESTRIAN_TIMINGS}, got {value!r}")
        elif key == "pedestrian_after":
            if value not in PEDESTRIAN_AFTER:
                raise ValueError(f"scenario_params['pedestrian_after'] must be one of {PEDESTRIAN_AFTER}, got {value!r}")
        else:
            lo, hi = FIELD_RANGES[key]
            if (
                isinstance(value, bool)
                or not isinstance(value, Real)
                or not math.isfinite(float(value))
                or not lo <= float(value) <= hi
            ):
                raise ValueError(f"scenario_params[{key!r}] must be a number in [{lo}, {hi}], got {value!r}")
            overrides[key] = float(value)


def at_speed(field: str, value: float, speed_mps: float) -> float:
    """``value`` of ``field`` (written for :data:`SCENARIO_SPEED_MPS`) at the ego speed ``speed_mps``.

    Scaled (:data:`DISTANCE_FIELDS`), shifted (:data:`RELATIVE_SPEED_FIELDS`) or unchanged
    (every other field); exactly ``value`` at 15 m/s.

    :param speed_mps: ego speed (m/s), > 0
    """
    if field in DISTANCE_FIELDS:
        return value * (speed_mps / SCENARIO_SPEED_MPS)
    if field in RELATIVE_SPEED_FIELDS:
        return value + (speed_mps - SCENARIO_SPEED_MPS)
    return value


def scenario_params(
    name: str,
    np_random: np.random.Generator | None = None,
    randomize: bool = False,
    overrides: dict[str, Any] | None = None,
    speed_mps: float = SCENARIO_SPEED_MPS,
) -> ScenarioParams:
    """Parameters of scenario ``name``: defaults at the ego speed, optionally randomized, then overridden.

    :param name: one of :data:`SCENARIOS`
    :param np_random: the env's seeded generator (required when ``randomize``)
    :param randomize: draw the fields of :data:`RANDOMIZATION_RANGES` uniformly (their ranges
        at ``speed_mps``)
    :param overrides: field values that replace the defaults (and the random draws), not scaled
    :param speed_mps: the ego speed (m/s), > 0: defaults and ranges keep their timing in seconds
        (:func:`at_speed`, module docstring)
    """
    if name not in SCENARIOS:
        raise ValueError(f"scenario must be one of {SCENARIOS}, got {name!r}")
    v = float(speed_mps)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"speed_mps must be finite and > 0 m/s, got {speed_mps!r}")
    params = DEFAULTS[name]
    scaled: dict[str, Any] = {f: at_speed(f, getattr(params, f), v) for f in (*DISTANCE_FIELDS, *RELATIVE_SPEED_FIELDS)}
    params = dataclasses.replace(params, **scaled)
    if randomize:
        if np_random is None:
            raise ValueError("randomize=True needs np_random (the env's seeded generator)")
        draws: dict[str, Any] = {
            key: float(np_random.uniform(at_speed(key, lo, v), at_speed(key, hi, v)))
            for key, (lo, hi) in RANDOMIZATION_RANGES[name].items()
        }
        params = dataclasses.replace(params, **draws)
    if overrides:
        check_scenario_overrides(overrides)
        values: dict[str, Any] = {k: (v if isinstance(v, (bool, str)) else float(v)) for k, v in overrides.items()}
        params = dataclasses.replace(params, **values)
    return params
