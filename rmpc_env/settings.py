"""The settings a controller is designed for: one typed object across the env-to-controller boundary.

The env puts a :class:`ControlSettings` into ``info["control"]`` (key
:data:`~rmpc_env.spec.CONTROL_INFO_KEY`) at ``reset`` and every step: the settings in effect
in the episode (taken at ``reset``; a ``configure`` in the middle of an episode takes effect at
the next one). A policy reads it with :func:`control_settings_of`, the one reader, which also
checks it against the observation it came with (:meth:`ControlSettings.check_observation`).

The defaults (:data:`DEFAULT_CONTROL`) are the default env's; :func:`rmpc_env.config.default_config`
takes its values from them. Every field is checked for its type and range when the object is
built (the ranges of the env config, :data:`CONTROL_RANGES`); a bad value raises ``ValueError``
naming the key and what is allowed. The object is also a read-only mapping of its fields
(``settings["speed_mps"]``, ``dict(settings)``); :meth:`ControlSettings.to_dict` and
:meth:`ControlSettings.from_mapping` convert to and from the plain dict of a record.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from numbers import Integral, Real
from typing import Any

import numpy as np

from rmpc_env.limits import SteeringLimits
from rmpc_env.model import DEFAULT_SPEED_MPS, DEFAULT_TS_S
from rmpc_env.plant import DEFAULT_SERVO_TIME_CONSTANT_S
from rmpc_env.sensors import DELAY_MAX_S, SENSOR_NOISE_KEYS, SENSOR_NOISE_MAX, SensorNoise, delay_steps, sensor_noise
from rmpc_env.spec import ACTION_TYPES, CONTROL_INFO_KEY, CONTROL_SETTINGS, OBSERVATION_MODES, ROAD_MUS, EgoNormalized

__all__ = [
    "CONTROL_RANGES",
    "DEFAULT_CONTROL",
    "SPEED_TOLERANCE_MPS",
    "ControlSettings",
    "control_settings_of",
    "in_range",
    "speed_departure",
]

_NOISE_FIELDS: dict[str, str] = {
    key: f"sensor_{key[: key.rindex('_')]}_std_{key[key.rindex('_') + 1 :]}" for key in SENSOR_NOISE_KEYS
}
"""The settings field of each :data:`rmpc_env.sensors.SENSOR_NOISE_KEYS` key (``position_m`` ->
``sensor_position_std_m``)."""

CONTROL_RANGES: dict[str, tuple[float, float, bool]] = {
    "control_period_s": (1e-3, 1.0, False),  # policy_frequency 1 .. 1000 Hz
    "steering_angle_max_rad": (0.0, 1.0, True),
    "steering_rate_max_radps": (0.0, 10.0, True),
    "speed_mps": (1.0, 40.0, False),
    "lane_width_m": (2.5, 6.0, False),
    "lanes_count": (2, 8, False),
    "steering_servo_time_constant_s": (0.0, 1.0, False),
    "road_mu": (0.05, 1.2, False),  # below 0.05 the tyre's peak force is too small for the plant's arithmetic
    "observation_objects": (1, 64, False),
    **{_NOISE_FIELDS[key]: (0.0, hi, False) for key, hi in SENSOR_NOISE_MAX.items()},
    "sensor_delay_s": (0.0, DELAY_MAX_S, False),
    "actuator_delay_s": (0.0, DELAY_MAX_S, False),
}
"""``(low, high, low_open)`` of every numeric setting, high included: the ranges of the env config
keys they come from (:func:`rmpc_env.config.validate_config` uses them)."""

SPEED_TOLERANCE_MPS: float = 1e-3
"""Largest difference between ``speed_mps`` and the observed ego speed ``obs["ego"][Ego.VX]`` (m/s)
that :meth:`ControlSettings.check_observation` accepts at a reset: the ego's longitudinal speed starts at
``speed_mps`` (and stays there unless ``ego_speed_control="idm"``), the observation is float32 (its rounding at
40 m/s is 2e-6 m/s)."""

_INTEGERS = frozenset({"lanes_count", "observation_objects"})
_CHOICES: dict[str, tuple[str, ...]] = {"action_type": ACTION_TYPES, "observation_mode": OBSERVATION_MODES}
_UNITS = {
    "control_period_s": " s",
    "steering_angle_max_rad": " rad",
    "steering_rate_max_radps": " rad/s",
    "speed_mps": " m/s",
    "lane_width_m": " m",
    "steering_servo_time_constant_s": " s",
    "sensor_delay_s": " s",
    "actuator_delay_s": " s",
}


def in_range(value: float, lo: float, hi: float = math.inf, lo_open: bool = False, hi_open: bool = False) -> bool:
    """Whether ``value`` is finite and in the range from ``lo`` to ``hi``, each end open or closed as its flag says
    (the comparison of every range check of the env's config, its settings and training's options)."""
    return math.isfinite(value) and (lo < value if lo_open else lo <= value) and (value < hi if hi_open else value <= hi)


def _interval(key: str) -> str:
    lo, hi, lo_open = CONTROL_RANGES[key]
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}]{_UNITS.get(key, '')}"


def _checked(key: str, value: Any, where: str) -> Any:
    """``value`` of setting ``key`` in its type (float, int or str), or ``ValueError`` naming ``where[key]``."""
    name = f"{where}[{key!r}]"
    if key in _CHOICES:
        if not isinstance(value, str) or value not in _CHOICES[key]:
            raise ValueError(f"{name} must be one of {_CHOICES[key]}, got {value!r}")
        return str(value)
    lo, hi, lo_open = CONTROL_RANGES[key]
    if key in _INTEGERS:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, Integral):
            raise ValueError(f"{name} must be an integer in {_interval(key)}, got {value!r}")
        number: float = int(value)
    else:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, Real) or not math.isfinite(float(value)):
            raise ValueError(f"{name} must be a finite number in {_interval(key)}, got {value!r}")
        number = float(value)
    if not in_range(number, lo, hi, lo_open):
        raise ValueError(f"{name} must be in {_interval(key)}, got {value!r}")
    return number


@dataclass(frozen=True)
class ControlSettings(Mapping[str, Any]):
    """The settings a controller must be designed for (``info["control"]``); defaults: the default env's.

    :param control_period_s: control period ``1 / policy_frequency`` (s)
    :param steering_angle_max_rad: steering angle limit ``steering_angle_max`` (rad)
    :param steering_rate_max_radps: steering rate limit ``steering_rate_max`` (rad/s)
    :param action_type: what the normalized action commands (one of :data:`~rmpc_env.spec.ACTION_TYPES`)
    :param speed_mps: the ego's longitudinal speed ``speed`` at the start (m/s): constant unless
        ``ego_speed_control="idm"`` (:mod:`rmpc_env.longitudinal`)
    :param lane_width_m: ``lane_width`` (m)
    :param lanes_count: ``lanes_count``
    :param steering_servo_time_constant_s: ``steering_servo_time_constant_s`` (s)
    :param road_mu: road adhesion ``road_mu`` (-)
    :param observation_mode: ``observation_mode`` (one of :data:`~rmpc_env.spec.OBSERVATION_MODES`)
    :param observation_objects: rows of ``obs["objects"]`` (``observation_objects``)
    :param sensor_position_std_m: noise standard deviation of the ego's measured ``x``, ``y`` (m), from ``sensor_noise``
        (:mod:`rmpc_env.sensors`); the next six likewise
    :param sensor_heading_std_rad: of its heading (rad)
    :param sensor_yaw_rate_std_radps: of its yaw rate (rad/s)
    :param sensor_lateral_speed_std_mps: of its body lateral speed (m/s)
    :param sensor_steering_angle_std_rad: of its steering angle (rad)
    :param sensor_object_position_std_m: of a road user's relative position, each axis (m)
    :param sensor_object_speed_std_mps: of a road user's velocity, each axis (m/s)
    :param sensor_delay_s: ``sensor_delay_s``, the observation's latency (s, whole control periods)
    :param actuator_delay_s: ``actuator_delay_s``, the command's dead time (s, whole control periods)
    :raises ValueError: a value of the wrong type or out of :data:`CONTROL_RANGES`, naming the key
    """

    control_period_s: float = DEFAULT_TS_S
    steering_angle_max_rad: float = SteeringLimits().angle_max_rad
    steering_rate_max_radps: float = SteeringLimits().rate_max_radps
    action_type: str = ACTION_TYPES[0]
    speed_mps: float = DEFAULT_SPEED_MPS
    lane_width_m: float = 4.0
    lanes_count: int = 3
    steering_servo_time_constant_s: float = DEFAULT_SERVO_TIME_CONSTANT_S
    road_mu: float = ROAD_MUS[0]
    observation_mode: str = OBSERVATION_MODES[0]
    observation_objects: int = 8
    sensor_position_std_m: float = 0.0
    sensor_heading_std_rad: float = 0.0
    sensor_yaw_rate_std_radps: float = 0.0
    sensor_lateral_speed_std_mps: float = 0.0
    sensor_steering_angle_std_rad: float = 0.0
    sensor_object_position_std_m: float = 0.0
    sensor_object_speed_std_mps: float = 0.0
    sensor_delay_s: float = 0.0
    actuator_delay_s: float = 0.0

    def __post_init__(self) -> None:
        for key in CONTROL_SETTINGS:
            object.__setattr__(self, key, _checked(key, getattr(self, key), "ControlSettings"))
        for key in ("sensor_delay_s", "actuator_delay_s"):
            delay_steps(getattr(self, key), self.control_period_s, key)

    # ------------------------------------------------------------------ building
    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> ControlSettings:
        """The settings of a (validated) env configuration (:func:`rmpc_env.config.default_config` keys)."""
        return cls(
            control_period_s=1.0 / float(config["policy_frequency"]),
            steering_angle_max_rad=config["steering_angle_max"],
            steering_rate_max_radps=config["steering_rate_max"],
            action_type=config["action_type"],
            speed_mps=config["speed"],
            lane_width_m=config["lane_width"],
            lanes_count=config["lanes_count"],
            steering_servo_time_constant_s=config["steering_servo_time_constant_s"],
            road_mu=config["road_mu"],
            observation_mode=config["observation_mode"],
            observation_objects=config["observation_objects"],
            **{_NOISE_FIELDS[key]: std for key, std in sensor_noise(config["sensor_noise"]).to_dict().items()},
            sensor_delay_s=config["sensor_delay_s"],
            actuator_delay_s=config["actuator_delay_s"],
        )

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = f"info[{CONTROL_INFO_KEY!r}]") -> ControlSettings:
        """The settings of a plain mapping (:meth:`to_dict`'s form, e.g. from a record), every key required.

        :param where: what ``mapping`` is, for the messages
        :raises ValueError: not a mapping, an unknown or a missing key, or a bad value (naming ``where[key]``)
        """
        if isinstance(mapping, ControlSettings):
            return mapping
        if not isinstance(mapping, Mapping):
            raise ValueError(f"{where} must be a mapping of {', '.join(CONTROL_SETTINGS)}, got {type(mapping).__name__}")
        unknown = sorted(str(key) for key in set(mapping) - set(CONTROL_SETTINGS))
        missing = [key for key in CONTROL_SETTINGS if key not in mapping]
        if unknown or missing:
            raise ValueError(
                f"{where} has unknown key(s) {unknown} and lacks {missing}; expected keys: {', '.join(CONTROL_SETTINGS)}"
            )
        return cls(**{key: _checked(key, mapping[key], where) for key in CONTROL_SETTINGS})

    def to_dict(self) -> dict[str, Any]:
        """The plain dict of the settings (JSON types), keys in the order of :data:`~rmpc_env.spec.CONTROL_SETTINGS`."""
        return {key: getattr(self, key) for key in CONTROL_SETTINGS}

    # ------------------------------------------------------------------ derived
    @property
    def steering_limits(self) -> SteeringLimits:
        """The steering actuator limits."""
        return SteeringLimits(self.steering_angle_max_rad, self.steering_rate_max_radps)

    @property
    def sensor_noise(self) -> SensorNoise:
        """The measurement noise's standard deviations (:class:`rmpc_env.sensors.SensorNoise`)."""
        return SensorNoise(**{key: getattr(self, field) for key, field in _NOISE_FIELDS.items()})

    @property
    def sensor_delay_steps(self) -> int:
        """``sensor_delay_s`` in control periods."""
        return delay_steps(self.sensor_delay_s, self.control_period_s, "sensor_delay_s")

    @property
    def actuator_delay_steps(self) -> int:
        """``actuator_delay_s`` in control periods."""
        return delay_steps(self.actuator_delay_s, self.control_period_s, "actuator_delay_s")

    @property
    def exact_sensors(self) -> bool:
        """Whether the observation is the true scene of the step: no noise and no sensor delay."""
        return not self.sensor_noise.active and self.sensor_delay_steps == 0

    def check_observation(self, obs: Mapping[str, Any], where: str = "reset(obs, info)") -> None:
        """Refuse an observation of another env: its ego speed or object count contradicts these settings.

        The speed is ``obs["ego"][Ego.VX]`` (``observation_mode="normalized"``: ``EgoNormalized.VX`` times
        :data:`rmpc_env.observation.SPEED_MAX_MPS`), within :data:`SPEED_TOLERANCE_MPS`; the object count is
        the rows of ``obs["objects"]`` (:func:`rmpc_env.spec.object_rows`, in both modes). A batch (leading
        axis = sub-env) is checked row by row.

        :param obs: the env's observation (physical or normalized, one or a batch)
        :param where: the caller, for the message
        :raises ValueError: naming both values
        """
        from rmpc_env.spec import OBJECT_FEATURES

        if not isinstance(obs, Mapping) or "ego" not in obs or "objects" not in obs:
            return  # not the env's Dict observation: the policy's own check names what it needs
        ego = np.asarray(obs["ego"], dtype=np.float64)
        objects = np.asarray(obs["objects"])
        batched = ego.ndim == 2
        # the rows of object_rows(obs), without its refusal of a length that is no multiple of 8: the
        # count then differs from observation_objects and the message below names the shape
        rows = objects.shape[-1] / len(OBJECT_FEATURES) if objects.ndim >= 1 else 0
        off = speed_departure(obs, self.speed_mps, self.observation_mode)
        if off is not None:
            at = f" (sub-env {off[0]})" if batched else ""
            raise ValueError(
                f"{where}: info[{CONTROL_INFO_KEY!r}]['speed_mps']={self.speed_mps:g} m/s contradicts the observation's "
                f"ego speed obs['ego'][VX]={off[1]:.6g} m/s{at} (tolerance {SPEED_TOLERANCE_MPS:g} m/s): "
                "the info is of another env than the observation"
            )
        if rows != self.observation_objects:
            raise ValueError(
                f"{where}: info[{CONTROL_INFO_KEY!r}]['observation_objects']={self.observation_objects} contradicts the "
                f"observation's {rows:g} object rows (obs['objects'] of shape {objects.shape}): the info is of another env "
                "than the observation"
            )

    # ------------------------------------------------------------------ mapping
    def __getitem__(self, key: str) -> Any:
        if key not in CONTROL_SETTINGS:
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(CONTROL_SETTINGS)

    def __len__(self) -> int:
        return len(CONTROL_SETTINGS)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, ControlSettings):
            return self.to_dict() == other.to_dict()
        if isinstance(other, Mapping):
            return self.to_dict() == dict(other)
        return NotImplemented

    def __hash__(self) -> int:
        return hash(tuple(self.to_dict().items()))


assert tuple(f.name for f in fields(ControlSettings)) == CONTROL_SETTINGS, "ControlSettings fields = CONTROL_SETTINGS"

DEFAULT_CONTROL: ControlSettings = ControlSettings()
"""The default env's settings (the defaults of the env config)."""


def _batched(value: np.ndarray, where: str) -> ControlSettings:
    """The one settings of a vector env's batched ``info["control"]`` (every sub-env's the same)."""
    items = [ControlSettings.from_mapping(item, where) for item in value.reshape(-1) if item is not None]
    if not items:
        raise ValueError(f"{where} holds no sub-env's settings")
    if any(item != items[0] for item in items[1:]):
        first = next(item for item in items[1:] if item != items[0])
        differ = [key for key in CONTROL_SETTINGS if first[key] != items[0][key]]
        raise ValueError(f"{where}: the sub-envs have different settings ({', '.join(differ)}); reset one policy per sub-env")
    return items[0]


def control_settings_of(
    info: Mapping[str, Any] | None, obs: Mapping[str, Any] | None = None, who: str = "reset(obs, info)"
) -> ControlSettings:
    """The env's settings of ``info`` (``info["control"]``), checked against ``obs``: the one reader of the policies.

    Accepts the env's :class:`ControlSettings`, its plain-dict form (every key, checked), and a vector
    env's batched info (``gymnasium.vector``: an object array, or a dict of arrays), whose sub-envs must
    share the settings.

    :param info: the env's ``reset`` (or ``step``) info
    :param obs: the observation that came with it (``None``: not checked), see
        :meth:`ControlSettings.check_observation`
    :param who: the caller, for the messages (e.g. ``"RLPolicy.reset(obs, info)"``)
    :raises ValueError: no ``info["control"]``, a bad one (naming the key), or one that contradicts ``obs``
    """
    where = f"info[{CONTROL_INFO_KEY!r}]"
    value = info.get(CONTROL_INFO_KEY) if isinstance(info, Mapping) else None
    if value is None:
        got = sorted(info) if isinstance(info, Mapping) else info
        raise ValueError(
            f"{who} needs the env's reset info with {where} (the control period, steering limits, action type and "
            f"speed the controller is designed for; RmpcLaneChange-v0 sets it), got info={got!r:.200}"
        )
    if isinstance(value, np.ndarray):
        settings = _batched(value, where)
    elif (
        isinstance(value, Mapping)
        and not isinstance(value, ControlSettings)
        and any(isinstance(v, np.ndarray) for v in value.values())
    ):  # a vector env's dict of arrays (an info dict of plain dicts)
        columns = {key: np.asarray(v).reshape(-1) for key, v in value.items() if not str(key).startswith("_")}
        count = max(column.size for column in columns.values())
        rows = np.empty(count, dtype=object)
        rows[:] = [{key: column[i].item() if column.size == count else column[0] for key, column in columns.items()}
                   for i in range(count)]  # fmt: skip
        settings = _batched(rows, where)
    else:
        settings = ControlSettings.from_mapping(value, where)
    if obs is not None:
        settings.check_observation(obs, who)
    return settings


def speed_departure(obs: Mapping[str, Any], speed_mps: float, observation_mode: str = "physical") -> tuple[int, float] | None:
    """The first ego speed of ``obs`` that is not ``speed_mps`` within :data:`SPEED_TOLERANCE_MPS` (NaN included).

    The speed is ``obs["ego"][Ego.VX]`` (``observation_mode="normalized"``: ``EgoNormalized.VX`` times
    :data:`rmpc_env.observation.SPEED_MAX_MPS`); a batch (leading axis = sub-env) is read row by row.

    :return: ``(row, speed)`` (row 0 for one observation; m/s), or ``None`` when every speed is ``speed_mps``
    """
    from rmpc_env.observation import SPEED_MAX_MPS
    from rmpc_env.spec import Ego

    ego = np.asarray(obs["ego"], dtype=np.float64)
    normalized = observation_mode == "normalized"
    speeds = (ego[..., EgoNormalized.VX] * SPEED_MAX_MPS if normalized else ego[..., Ego.VX]).reshape(-1)
    off = np.flatnonzero(~(np.abs(speeds - speed_mps) <= SPEED_TOLERANCE_MPS))
    return (int(off[0]), float(speeds[off[0]])) if off.size else None
