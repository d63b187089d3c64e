"""Episode tasks of the benchmark: play one episode, run a resumable sweep.

One task is one episode ``(controller, scenario, mu, seed)``: :func:`run_episode` builds
``gym.make(rmpc_env.spec.ENV_ID)`` (with the controller's action type,
``controllers.base.POLICY_ACTION_TYPES``, and an agent's observation mode,
:attr:`controllers.agents.AgentSpec.observation_mode`, unless the task's env config sets them), resets it,
then builds ``controllers.make(controller)`` and resets it with the env's reset info, so the
controller is designed for the env's settings (``info["control"]``) or refuses; it returns
one :class:`~benchmarks.records.EpisodeRecord` (metrics, every step's computation times,
and optionally the per-step series needed for the figures, all stored compactly; the metrics and series are
of the physical scene whatever observation the agent acts on, so the records of agents on different
observations compare). :func:`run_sweep` appends each record
to a :class:`~benchmarks.records.ResultsStore` as soon as it finishes, so an interrupted
sweep keeps what it finished and resumes by skipping the keys already in the file.

An agent cannot take the sweep with it: whatever its ``act`` raises (an exception,
``SystemExit``, a ``KeyboardInterrupt`` the user did not cause: see :func:`user_interrupts`),
an action that is ``None``, of another shape than the env's action space or not finite, and
an episode longer than its ``timeout_s`` (:class:`EpisodeTimeout`, a ``SIGALRM`` timer in the
main thread) end the episode with a failed record that names the reason, the same in a worker
process and in this one.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import math
import signal
import threading
import time
import traceback
import warnings
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from benchmarks.metrics import DEFAULT_STATE_MAX, ERROR_STATE_NAMES, episode_metrics
from benchmarks.records import (
    SERIES_QUANTA,
    TIMING_SERIES,
    EpisodeRecord,
    RecordKey,
    ResultsStore,
    encode_array,
    jsonable,
    scenario_file_label,
)
from benchmarks.video import caption_lines, draw_overlay, scene_overlay, write_video
from controllers.base import INTERVENTION_REASONS
from rmpc_env.settings import control_settings_of
from rmpc_env.spec import ENV_ID, V2X, Ego, v2x_warning_on

if TYPE_CHECKING:
    from benchmarks.executors import Executor
    from controllers.agents import AgentSpec
    from controllers.base import Policy

__all__ = [
    "EpisodeTask",
    "EpisodeTimeout",
    "estimation_metrics",
    "failed_record",
    "make_env",
    "make_policy",
    "play_episode",
    "run_episode",
    "run_sweep",
    "user_interrupts",
]
"""Safety cap on the number of steps of one episode (the env's own time limit ends it first)."""

_SNAPSHOT_EVENTS = ("start", "warning", "pedestrian")
_N_ERRORS = len(ERROR_STATE_NAMES)


@dataclass(frozen=True)
class EpisodeTask:
    """One benchmark episode.

    :param controller: a name of ``controllers.POLICY_NAMES``, or the label of ``agent``
    :param scenario: an env scenario (``normal``, ``aggressive``, ``unexpected``)
    :param mu: road adhesion coefficient (-)
    :param seed: seed of ``env.reset`` (traffic, plant stiffness)
    :param env_config: extra env config entries (for example ``{"duration": 8.0}``)
    :param keep_series: store the per-step series in the record (for the figures); the
        per-step computation times (``timings``) are stored in every record
    :param record_path: write a video of the episode's ``rgb_array`` frames there, MP4 or GIF
        after its suffix, each frame captioned with controller, scenario, mu and its env time
        (:func:`benchmarks.video.write_video`; None: no video)
    :param controller_options: keyword arguments of ``controllers.make(controller, **options)``
        (for example ``{"yaw_ref_decay": 0.99}``); not part of :attr:`key`, so a sweep over
        options needs its own results store
    :param agent: the agent to load in the worker (:func:`controllers.agents.load_agent`) when
        it is not the built-in ``controller``; its label must be ``controller``
    :param timeout_s: wall-clock limit of the episode (s), env construction included; ``None``: none.
        Not part of :attr:`key`
    :param scenario_file: the CommonRoad XML file of a recorded scene (the env's ``scenario="commonroad"``,
        ``commonroad_file``); ``scenario`` is then its label :func:`scenario_file_label`. Stored in the record
    """

    controller: str
    scenario: str
    mu: float
    seed: int
    env_config: Mapping[str, Any] = field(default_factory=dict)
    keep_series: bool = True
    record_path: str | None = None
    controller_options: Mapping[str, Any] = field(default_factory=dict)
    agent: AgentSpec | None = None
    timeout_s: float | None = None
    scenario_file: str | None = None

    def __post_init__(self) -> None:
        if self.agent is not None and self.agent.label != self.controller:
            raise ValueError(f"EpisodeTask: controller {self.controller!r} must be the agent's label {self.agent.label!r}")
        if self.scenario_file is not None and self.scenario != scenario_file_label(self.scenario_file):
            raise ValueError(
                f"EpisodeTask: the scenario of scenario_file {self.scenario_file!r} must be "
                f"{scenario_file_label(self.scenario_file)!r}, got {self.scenario!r}"
            )
        if self.timeout_s is not None and not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"EpisodeTask: timeout_s must be a finite number of seconds > 0, got {self.timeout_s!r}")

    @property
    def design(self) -> str | None:
        """The RMPC design of a built-in controller (``"paper"``, ``"project"``), ``None`` for any other."""
        if self.agent is not None and self.agent.kind != "builtin":
            return None
        from controllers.base import split_design

        return split_design(self.agent.source if self.agent is not None else self.controller)[1]

    @property
    def key(self) -> RecordKey:
        """The ``(controller, scenario, mu, seed)`` key of the task's record."""
        return (self.controller, self.scenario, float(self.mu), int(self.seed))


class EpisodeTimeout(BaseException):
    """The episode ran longer than its task's ``timeout_s`` (not an ``Exception``: an agent's ``except Exception``
    cannot swallow it)."""


_USER_INTERRUPTED = threading.Event()
"""Set by the SIGINT handler of :func:`user_interrupts`: the user pressed Ctrl-C (not the agent's own raise)."""


@contextlib.contextmanager
def user_interrupts() -> Iterator[None]:
    """Tell a ``KeyboardInterrupt`` from the user (SIGINT, Ctrl-C) from one the agent raises itself.

    Inside, SIGINT sets a flag and then does what it did before (raise ``KeyboardInterrupt``);
    :func:`run_episode` re-raises a ``KeyboardInterrupt`` only when the flag is set, and records
    any other one as the agent's failure. Only in the main thread (signals are delivered there);
    elsewhere it does nothing, and every ``KeyboardInterrupt`` counts as the user's.
    """
    if threading.current_thread() is not threading.main_thread():
        _USER_INTERRUPTED.set()  # cannot tell them apart: treat every one as the user's
        yield
        return
    previous = signal.getsignal(signal.SIGINT)

    def on_sigint(signum: int, frame: Any) -> None:
        _USER_INTERRUPTED.set()
        if callable(previous):
            previous(signum, frame)
        raise KeyboardInterrupt

    _USER_INTERRUPTED.clear()
    signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _user_stop(error: BaseException) -> bool:
    """Whether ``error`` stops the sweep (the user's Ctrl-C) rather than fails the episode."""
    return isinstance(error, KeyboardInterrupt) and (_USER_INTERRUPTED.is_set() or not _watching_sigint())


def _watching_sigint() -> bool:
    handler = signal.getsignal(signal.SIGINT)
    return getattr(handler, "__qualname__", "").startswith("user_interrupts.")


class _EpisodeAlarm:
    """Raise :class:`EpisodeTimeout` in the main thread ``timeout_s`` after :meth:`start` (``signal.setitimer``),
    unless :meth:`cancel` came first; does nothing without a timeout or outside the main thread."""

    def __init__(self, timeout_s: float | None) -> None:
        self.timeout_s = timeout_s
        self.armed = False
        self.previous: Any = None

    def _on_alarm(self, signum: int, frame: Any) -> None:
        if self.armed:
            self.armed = False
            raise EpisodeTimeout(f"the episode ran longer than its timeout of {self.timeout_s:g} s")

    def start(self) -> None:
        if self.timeout_s is None or threading.current_thread() is not threading.main_thread():
            return
        self.previous = signal.signal(signal.SIGALRM, self._on_alarm)
        self.armed = True
        signal.setitimer(signal.ITIMER_REAL, float(self.timeout_s))

    def cancel(self) -> None:
        if self.previous is None:
            return
        self.armed = False
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, self.previous)
        self.previous = None


def _record_head(task: EpisodeTask) -> dict[str, Any]:
    """What ran: the key fields, the design and the env config of ``task``'s record."""
    return {
        "controller": task.controller,
        "design": task.design,
        "scenario": task.scenario,
        "mu": float(task.mu),
        "seed": int(task.seed),
        "env_config": dict(task.env_config),
        **({"scenario_file": task.scenario_file} if task.scenario_file is not None else {}),
    }


def failed_record(task: EpisodeTask, reason: str, wall_time_s: float = float("nan")) -> EpisodeRecord:
    """The record of ``task``'s episode that failed for ``reason`` (no metrics, no series)."""
    record: dict[str, Any] = {
        **_record_head(task),
        "status": "failed",
        "error": reason,
        "metrics": None,
        "series": None,
        "snapshot": None,
        "wall_time_s": float(wall_time_s),
    }
    return cast(EpisodeRecord, jsonable(record))


def _checked_action(action: Any, space: Any) -> np.ndarray:
    """The agent's action as an array of the env's action shape, finite; else a ValueError saying what it is."""
    if action is None:
        raise ValueError("the agent's act(obs) returned None, not an action")
    try:
        array = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"the agent's act(obs) returned a {type(action).__name__}, not an array of numbers") from None
    shape = getattr(space, "shape", None)
    if shape is not None and array.shape != tuple(shape):
        raise ValueError(f"the agent's act(obs) returned an action of shape {array.shape}, the env's is {tuple(shape)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"the agent's act(obs) returned a non-finite action {array.tolist()}")
    return np.asarray(action)


# --------------------------------------------------------------------------- one episode


def make_env(task: EpisodeTask):
    """The task's env: ``RmpcLaneChange-v0`` with its scenario, ``mu``, the controller's (or
    agent's) action type, an agent's observation mode and the task's env config (which wins); rendering
    offscreen if it records a video."""
    import gymnasium as gym

    import rmpc_env  # noqa: F401  (registers RmpcLaneChange-v0)
    from controllers.base import POLICY_ACTION_TYPES, split_design

    if task.agent is not None:
        action_type = task.agent.action_type
    else:
        action_type = POLICY_ACTION_TYPES.get(split_design(task.controller)[0], "steering_rate")
    config = {"scenario": task.scenario, "road_mu": float(task.mu), "action_type": action_type}
    if task.scenario_file is not None:
        config.update(scenario="commonroad", commonroad_file=task.scenario_file)
    if task.agent is not None:
        config["observation_mode"] = task.agent.observation_mode
    config.update(dict(task.env_config))
    kwargs: dict[str, Any] = {}
    if task.record_path is not None:
        config["offscreen_rendering"] = True
        kwargs["render_mode"] = "rgb_array"
    return gym.make(ENV_ID, config=config, disable_env_checker=True, **kwargs)


def _road_users(env) -> list[Any]:
    """The other road users of the highway-env road (vehicles, pedestrian, obstacles)."""
    base = env.unwrapped
    road = getattr(base, "road", None)
    if road is None:
        return []
    ego = getattr(base, "vehicle", None)
    users = list(getattr(road, "vehicles", [])) + list(getattr(road, "objects", []))
    return [user for user in users if user is not ego]


def _user_kind(user: Any) -> str:
    """``"vehicle"``, ``"pedestrian"`` or ``"obstacle"``: the name of :func:`rmpc_env.traffic.kind_of`."""
    from rmpc_env.traffic import kind_of

    return kind_of(user).name.lower()


def _diag_time(diagnostics: Mapping[str, Any], key: str) -> float:
    value = diagnostics.get(key)
    try:
        return float(value) if value is not None else float("nan")
    except (TypeError, ValueError):
        return float("nan")


def _diag_xi(diagnostics: Mapping[str, Any]) -> np.ndarray:
    xi = diagnostics.get("xi")
    out = np.full(_N_ERRORS, np.nan)
    if xi is not None:
        values = np.ravel(np.asarray(xi, dtype=float))[:_N_ERRORS]
        out[: values.size] = values
    return out


class _PassiveReference:
    """Error state for a policy that has no planner of its own (the RL baseline).

    Runs the APF planner on the same observations, for measurement only (outside the
    timed ``act`` call), so every controller's errors are taken against the same kind of
    plan.
    """

    def __init__(self, obs: Mapping[str, Any], info: Mapping[str, Any], Ts: float) -> None:
        from controllers.planning import APFPlanner, plan_error

        self._plan_error = plan_error
        self._planner = APFPlanner(Ts=Ts)
        self._planner.reset(obs, info)
        self.trajectory: Any = None
        """The last plan (:class:`controllers.planning.Trajectory`), None before the first :meth:`xi`."""

    def xi(self, obs: Mapping[str, Any]) -> np.ndarray:
        """The error state ``[e_y, de_y, e_psi, de_psi]`` (m, m/s, rad, rad/s) against a fresh plan."""
        self.trajectory = self._planner.step(obs)
        return self._plan_error(obs, self.trajectory)[:_N_ERRORS]


def _physical_observation(env, obs: Mapping[str, Any]) -> Mapping[str, Any]:
    """The true physical observation of the env's scene: ``obs`` itself, or the env's with
    ``observation_mode="normalized"`` or with sensors that are not exact (``obs`` is then a measurement).

    The metrics, the figures' series and the passive reference are physical quantities of the true
    scene, whatever observation the policy acts on.
    """
    base = env.unwrapped
    if base.episode_config["observation_mode"] == "physical" and base.control_settings.exact_sensors:
        return obs
    return base.physical_observation()


def _true_xi(physical: Mapping[str, Any], diagnostics: Mapping[str, Any]) -> np.ndarray:
    """The true error ``[e_y, de_y, e_psi, de_psi]`` of the ego against the policy's plan (NaN without a plan)."""
    from controllers.planning import plan_error

    trajectory = diagnostics.get("trajectory")
    if trajectory is None:
        return np.full(_N_ERRORS, np.nan)
    return plan_error(physical, trajectory)[:_N_ERRORS]


def _step_xi(
    physical: Mapping[str, Any],
    diagnostics: Mapping[str, Any],
    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    exact: bool,
) -> np.ndarray:
    """The error state of a step's metrics: the policy's own when it is the true one (``exact`` sensors and actuator,
    and no estimate: no ``xi_measured``), else the true error against its plan, with ``(true, policy's, raw
    measurement's)`` appended to ``rows``."""
    if exact and diagnostics.get("xi_measured") is None:
        return _diag_xi(diagnostics)
    xi = _true_xi(physical, diagnostics)
    measured = diagnostics.get("xi_measured")
    rows.append((xi, _diag_xi(diagnostics), _diag_xi({"xi": measured}) if measured is not None else _diag_xi({})))
    return xi


def _add_estimation(record: dict[str, Any], rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
    """Add :func:`estimation_metrics` of an episode's ``(true, policy's, measured)`` error rows (if any) to ``record``."""
    if not rows:
        return
    true_xi, policy_xi, measured_xi = (np.array(column) for column in zip(*rows, strict=True))
    record["metrics"].update(estimation_metrics(true_xi, policy_xi, measured_xi))
    record["xi_source"] = "true state against the policy's plan (the policy acted on its measurement or estimate)"


def estimation_metrics(true_xi: np.ndarray, policy_xi: np.ndarray, measured_xi: np.ndarray) -> dict[str, float]:
    """How far what the policy acted on was from the true error (episodes with sensors that are not exact).

    :param true_xi: (T, 4) the true error against the policy's plans
    :param policy_xi: (T, 4) the error the tracker acted on (the estimate, or the raw measurement)
    :param measured_xi: (T, 4) the error of the raw measurement (NaN where the policy has no estimator)
    :return: ``e_y_policy_error_rms_m``, ``e_y_policy_error_max_m``, ``e_y_measured_error_rms_m`` (NaN if unknown)
    """

    def rms(values: np.ndarray) -> float:
        values = values[np.isfinite(values)]
        return float(np.sqrt(np.mean(values**2))) if values.size else float("nan")

    policy_error = policy_xi[:, 0] - true_xi[:, 0]
    finite = policy_error[np.isfinite(policy_error)]
    return {
        "e_y_policy_error_rms_m": rms(policy_error),
        "e_y_policy_error_max_m": float(np.max(np.abs(finite))) if finite.size else float("nan"),
        "e_y_measured_error_rms_m": rms(measured_xi[:, 0] - true_xi[:, 0]),
    }


def _snapshot(obs: Mapping[str, Any], time_s: float) -> dict[str, Any]:
    return {"time_s": float(time_s), "obs": {name: np.asarray(value, dtype=float).tolist() for name, value in obs.items()}}


class _EpisodeRecorder:
    """Collects the per-step rows of one episode and turns them into series and a snapshot.

    Row ``k`` holds the state observed at ``t[k]``, the action computed from it (and its
    computation time) and the env's ``info`` after applying it: ``time_end_s`` (its
    ``time_s``), ``lateral_acceleration_mps2``, and ``warning_onset_s`` (``time_end_s`` minus
    the physical observation's ``v2x[TIME_SINCE_WARNING]``, NaN while no warning is on).
    """

    FLAGS = (
        "angle_limited",
        "rate_limited",
        "action_clipped",
        "servo_rate_saturated",
        "crashed",
        "offroad",
        "lane_change_completed",
    )

    def __init__(self, env, obs: Mapping[str, Any], time_s: float) -> None:
        self._env = env
        self.rows: dict[str, list[Any]] = defaultdict(list)
        self.users: list[Any] = []
        self._user_index: dict[int, int] = {}
        self.snapshot_event = "start"
        self.snapshot = _snapshot(obs, time_s) | {"event": "start"}

    def before_step(
        self,
        time_s: float,
        obs: Mapping[str, Any],
        info: Mapping[str, Any],
        act_time_s: float,
        diagnostics: Mapping[str, Any],
        xi: np.ndarray,
    ) -> None:
        rows = self.rows
        rows["t"].append(time_s)
        rows["act_time_s"].append(act_time_s)
        rows["planner_time_s"].append(_diag_time(diagnostics, "planner_time_s"))
        rows["tracker_time_s"].append(_diag_time(diagnostics, "tracker_time_s"))
        rows["input_request"].append(float(diagnostics.get("input_request", np.nan)))
        rows["input_limit"].append(float(diagnostics.get("input_limit", np.nan)))
        rows["planner_reanchored"].append(bool((diagnostics.get("plan") or {}).get("reanchored", False)))
        filtered = "intervened" in diagnostics  # a safety filter's step: 1/0 per reason, NaN for other policies
        reasons = diagnostics.get("intervention_reasons") or ()
        rows["intervened"].append(float(bool(diagnostics["intervened"])) if filtered else np.nan)
        for reason in INTERVENTION_REASONS:
            rows[f"intervened_{reason}"].append(float(reason in reasons) if filtered else np.nan)
        rows["xi"].append(xi)
        rows["ego_xy"].append(np.asarray(obs["ego"], dtype=float)[[Ego.X, Ego.Y]])
        present = _road_users(self._env)
        for user in present:  # road users keep their column; late arrivals get a new one
            if id(user) not in self._user_index:
                self._user_index[id(user)] = len(self.users)
                self.users.append(user)
        positions = np.full((len(self.users), 2), np.nan)
        for user in present:
            positions[self._user_index[id(user)]] = np.asarray(user.position, dtype=float)[:2]
        rows["users_xy"].append(positions)
        # the APF heat map of the report shows the observation of the first step that sees
        # the pedestrian, else of the first step after the V2X warning
        event = "pedestrian" if info.get("pedestrian_visible") else ("warning" if info.get("v2x_warning") else "start")
        if _SNAPSHOT_EVENTS.index(event) > _SNAPSHOT_EVENTS.index(self.snapshot_event):
            self.snapshot_event = event
            self.snapshot = _snapshot(obs, time_s) | {"event": event}

    def after_step(self, reward: float, info: Mapping[str, Any], obs: Mapping[str, Any]) -> None:
        rows = self.rows
        time_end = float(info.get("time_s", np.nan))
        v2x = np.asarray(obs["v2x"], dtype=float)
        rows["time_end_s"].append(time_end)
        rows["warning_onset_s"].append(time_end - v2x[V2X.TIME_SINCE_WARNING] if v2x_warning_on(v2x) else np.nan)
        rows["lateral_acceleration_mps2"].append(float(info.get("lateral_acceleration_mps2", np.nan)))
        rows["reward"].append(float(reward))
        rows["steering_angle"].append(float(info.get("steering_angle", np.nan)))
        rows["steering_rate"].append(float(info.get("steering_rate_applied", np.nan)))
        rows["steering_cmd"].append(float(info.get("steering_cmd", np.nan)))
        rows["steering_angle_cmd"].append(float(info.get("steering_angle_cmd", np.nan)))
        rows["steering_rate_cmd"].append(float(info.get("steering_rate_cmd", np.nan)))
        rows["min_distance_m"].append(float(info.get("min_distance_m", np.nan)))
        for flag in self.FLAGS:
            rows[flag].append(bool(info.get(flag, False)))
        if "goal_reached" in info:  # a recorded scene's goal region (CommonRoad)
            rows["goal_reached"].append(bool(info["goal_reached"]))

    def series(self) -> dict[str, np.ndarray]:
        """All rows as arrays: ``(T,)``, ``xi (T, 4)``, ``ego_xy (T, 2)``, ``users_xy (T, M, 2)``."""
        steps = len(self.rows["t"])
        series = {name: np.asarray(values) for name, values in self.rows.items() if name != "users_xy"}
        series["xi"] = np.asarray(self.rows["xi"], dtype=float).reshape(steps, _N_ERRORS)
        series["ego_xy"] = np.asarray(self.rows["ego_xy"], dtype=float).reshape(steps, 2)
        users_xy = np.full((steps, len(self.users), 2), np.nan)
        for k, positions in enumerate(self.rows["users_xy"]):
            users_xy[k, : len(positions)] = positions
        series["users_xy"] = users_xy
        return series

    def stored_series(self, series: Mapping[str, np.ndarray]) -> dict[str, Any]:
        """The figure series in their compact form, with the road users' kinds and sizes (m)."""
        stored: dict[str, Any] = {}
        for name, quantum in SERIES_QUANTA.items():
            try:
                stored[name] = encode_array(series[name], quantum)
            except ValueError:  # values too large for the quantum (an extreme config): float32
                stored[name] = encode_array(series[name])
        stored["users_kind"] = [_user_kind(user) for user in self.users]
        stored["users_size"] = [
            [float(getattr(user, "LENGTH", 0.0)), float(getattr(user, "WIDTH", 0.0))] for user in self.users
        ]
        return stored


def make_policy(task: EpisodeTask, env: Any = None) -> Policy:
    """The task's policy: ``controllers.make(controller)``, or its agent loaded by :func:`controllers.agents.load_agent`.

    :param env: the episode's env (an SB3 model's spaces are its spaces)
    """
    import controllers

    if task.agent is not None:
        from controllers.agents import load_agent

        return load_agent(task.agent, env, **dict(task.controller_options))
    return controllers.make(task.controller, **dict(task.controller_options))


def play_episode(task: EpisodeTask) -> Iterator[tuple[Any, Policy, dict[str, Any]]]:
    """Play ``task``'s episode in a short loop, without the record (for instruments that read the env or
    the policy at every step): :func:`make_env`, ``reset(seed=task.seed)``, :func:`make_policy` reset on
    the reset's output, then one ``env.step(policy.act(obs))`` per iteration.

    :return: an iterator of ``(env, policy, info)`` after each step, the last one with the step that ended
        the episode; the env is closed when it ends or is closed
    """
    env = make_env(task)
    try:
        obs, info = env.reset(seed=int(task.seed))
        policy = make_policy(task, env)
        policy.reset(obs, info)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            done = terminated or truncated
            yield env, policy, info
    finally:
        env.close()


class _VideoEvents:
    """The env times (s) of the episode's events a video marks: the V2X warning and the pedestrian's emergence."""

    def __init__(self) -> None:
        self.events: list[tuple[str, float]] = []
        self._seen: set[str] = set()

    def update(self, info: Mapping[str, Any], time_s: float) -> list[tuple[str, float]]:
        """Add the events that ``info`` (of the step that ended at ``time_s``) reports for the first time."""
        for key, text in (("v2x_warning", "V2X warning"), ("pedestrian_visible", "pedestrian emerges")):
            if info.get(key) and key not in self._seen:
                self._seen.add(key)
                self.events.append((f"{text} at t = {time_s:.2f} s", time_s))
        return self.events


def _plan_points(diagnostics: Mapping[str, Any], reference: _PassiveReference | None) -> tuple[np.ndarray | None, str]:
    """The plan of the step, ``(N, 2)`` world points (m) or None, and its legend label."""
    if reference is not None:
        trajectory, label = reference.trajectory, "APF plan (not followed)"
    else:
        trajectory, label = diagnostics.get("trajectory"), "planned path"
    if trajectory is None:
        return None, label
    return np.stack([np.asarray(trajectory.x, dtype=float), np.asarray(trajectory.y, dtype=float)], axis=1), label


def _write_video(
    task: EpisodeTask, path: str, frames: list[np.ndarray], frame_times: list[float], Ts: float, record: dict[str, Any]
) -> None:
    """Write the episode's captioned video to ``path``; on failure the record keeps its metrics and notes why."""
    try:
        captions = [caption_lines(task.controller, task.scenario, task.mu, t, seed=int(task.seed)) for t in frame_times]
        write_video(frames, path, 1.0 / Ts, captions=captions)
        record["video"] = path
    except (ImportError, OSError, ValueError, RuntimeError) as error:  # the metrics are kept, the video is not
        warnings.warn(f"episode {task.key}: video {path} not written ({error})", UserWarning, stacklevel=3)
        record["video_error"] = f"{type(error).__name__}: {error}"


def _prepare_speeds(policy: Policy, env: Any) -> None:
    """With an ego whose speed varies (``ego_speed_control`` not ``"constant"``, :mod:`rmpc_env.longitudinal`), build
    the policy's designs for the speeds up to the start speed before the steps are timed (``prepare_speeds``)."""
    prepare_speeds = getattr(policy, "prepare_speeds", None)
    if callable(prepare_speeds) and getattr(env.unwrapped, "ego_speed_control", "constant") != "constant":
        prepare_speeds(0.0, float(env.unwrapped.episode_config["speed"]))


def run_episode(task: EpisodeTask) -> EpisodeRecord:
    """Play one episode and return its record.

    A controller (or env) that raises is caught: the record then has ``status="failed"``
    and the error text, so a sweep goes on (see the module docstring: ``SystemExit``, the agent's
    own ``KeyboardInterrupt``, a bad action and the task's timeout too).

    :return: the episode's record, JSON-serializable (``video`` only with ``record_path``)
    """
    record: dict[str, Any] = {
        **_record_head(task),
        "status": "ok",
        "error": None,
        "metrics": None,
        "series": None,
        "snapshot": None,
        "xi_source": "policy",
        "xi_max": list(DEFAULT_STATE_MAX),
    }
    started = time.perf_counter()
    env = None
    froze = False
    alarm = _EpisodeAlarm(task.timeout_s)
    try:
        alarm.start()
        env = make_env(task)
        obs, info = env.reset(seed=int(task.seed))
        policy = make_policy(task, env)
        check_spaces = getattr(policy, "check_spaces", None)
        if callable(check_spaces):  # an external model refuses spaces it was not trained on
            check_spaces(env.observation_space, env.action_space)
        policy.reset(obs, info)  # designs the controller for info["control"], or raises ValueError
        config = env.unwrapped.episode_config
        _prepare_speeds(policy, env)
        settings = control_settings_of(info, who="the harness")
        Ts = settings.control_period_s
        record["actuator"] = {
            "action_type": settings.action_type,
            "Ts": Ts,
            "steering_rate_max": settings.steering_rate_max_radps,
            "steering_angle_max": settings.steering_angle_max_rad,
            "steering_servo_time_constant_s": settings.steering_servo_time_constant_s,
        }
        record["observation_mode"] = settings.observation_mode
        reference: _PassiveReference | None = None
        # the policy's own error is the true one: exact sensors, no dead time, and no estimate of its own
        exact = settings.exact_sensors and settings.actuator_delay_steps == 0
        estimation_rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (true, policy, measured) xi
        physical = _physical_observation(env, obs)
        recorder = _EpisodeRecorder(env, physical, float(info.get("time_s", 0.0)))
        frames: list[np.ndarray] = []
        frame_times: list[float] = []  # env time (s) of each frame
        events = _VideoEvents()
        # the env truncates itself after its ``duration``; nothing else cuts the episode
        max_steps = round(float(config["duration"]) * float(config["policy_frequency"])) + 1
        # the objects alive now (modules, solvers, the env) are exempt from the collector during the
        # episode: a full collection then walks only the episode's own objects, not a long pause
        # inside a timed step (measured in the one-worker run); undone in `finally`, and left alone if
        # the caller froze objects itself (gc.unfreeze would undo theirs)
        if gc.get_freeze_count() == 0:
            gc.collect()
            gc.freeze()
            froze = True
        for step in itertools.count():
            if step > max_steps:
                raise RuntimeError(
                    f"the env did not end the episode after {max_steps} steps (duration {config['duration']} s)"
                )
            tic = time.perf_counter()
            action = _checked_action(policy.act(obs), env.action_space)
            act_time = time.perf_counter() - tic
            diagnostics = getattr(policy, "diagnostics", None) or {}
            if reference is None and diagnostics.get("xi") is None:
                reference = _PassiveReference(physical, info, Ts)  # first step: obs, info are the reset's
                record["xi_source"] = "passive APF planner (the policy has no plan of its own)"
            xi = reference.xi(physical) if reference is not None else _step_xi(physical, diagnostics, estimation_rows, exact)
            recorder.before_step(float(info.get("time_s", 0.0)), physical, info, act_time, diagnostics, xi)
            obs, reward, terminated, truncated, info = env.step(action)
            physical = _physical_observation(env, obs)
            recorder.after_step(reward, info, physical)
            if task.record_path is not None:
                frame = env.render()
                if frame is not None:
                    frame_time = float(info.get("time_s", env.unwrapped.time))
                    plan, plan_label = _plan_points(diagnostics, reference)
                    overlay = scene_overlay(env, plan, events.update(info, frame_time), frame_time, plan_label)
                    frames.append(draw_overlay(np.asarray(frame), overlay))
                    frame_times.append(frame_time)
            if terminated or truncated:
                break
        series = recorder.series()
        record["metrics"] = episode_metrics(series, DEFAULT_STATE_MAX, period_s=Ts)
        _add_estimation(record, estimation_rows)
        record["snapshot"] = recorder.snapshot
        # every step's times of every episode, float32 (exact pooled percentiles in the report)
        record["timings"] = {name: encode_array(series[name]) for name in TIMING_SERIES}
        if task.keep_series:
            record["series"] = recorder.stored_series(series)
        if task.record_path is not None and frames:
            _write_video(task, task.record_path, frames, frame_times, Ts, record)
    except (Exception, SystemExit, KeyboardInterrupt, EpisodeTimeout) as error:
        alarm.cancel()
        if _user_stop(error):
            raise
        record.pop("timings", None)
        record.update(
            status="failed",
            metrics=None,
            series=None,
            error=f"{type(error).__name__}: {error}\n" + traceback.format_exc(limit=6),
        )
    finally:
        alarm.cancel()
        if froze:
            gc.unfreeze()
        if env is not None:
            with contextlib.suppress(Exception):
                env.close()
    record["wall_time_s"] = time.perf_counter() - started
    return cast(EpisodeRecord, jsonable(record))


# --------------------------------------------------------------------------- sweep


def run_sweep(
    tasks: Iterable[EpisodeTask],
    store: ResultsStore,
    executor: Executor,
    progress: bool = True,
    retry_failed: bool = False,
) -> list[EpisodeRecord]:
    """Run the tasks not yet in ``store`` and append each record as soon as it finishes.

    :param tasks: the episodes of the sweep
    :param store: results file; its finished keys are skipped (resume)
    :param executor: maps a list of tasks to an iterator of records in completion order
        (see :mod:`benchmarks.executors`)
    :param progress: show a tqdm bar with the running success rate
    :param retry_failed: run again the episodes recorded as failed
    :return: the records produced by this call
    """
    from tqdm.auto import tqdm

    done = store.finished_keys(retry_failed=retry_failed)
    pending = [task for task in tasks if task.key not in done]
    records: list[EpisodeRecord] = []
    successes = failures = 0
    with tqdm(total=len(pending), desc="episodes", unit="ep", disable=not progress, dynamic_ncols=True) as bar:
        for record in executor(pending):
            store.append(record)
            records.append(record)
            metrics = record.get("metrics") or {}
            successes += bool(metrics.get("success", False))
            failures += record.get("status") != "ok"
            bar.set_postfix(success=f"{successes / len(records):.0%}", failed=failures, last=record["controller"])
            bar.update(1)
    return records
