"""The interfaces between the parts: :class:`Tracker`, :class:`Policy` and their diagnostics.

A *tracker* is the lower layer: it maps the error state ``xi`` against the planned trajectory
to the steering input of one control period. A *policy* acts on the env's Dict observation
(``RmpcLaneChange-v0``) and returns the env's normalized action; its :meth:`Policy.predict`
has the signature of stable-baselines3's ``PolicyPredictor``, so SB3 helpers such as
``evaluate_policy`` accept a built-in policy bound to the env (``controllers.make(name, env=env)``,
:mod:`controllers.binding`), which then needs no ``reset``.

Both are :class:`typing.Protocol` classes (``runtime_checkable``: ``isinstance`` checks the
members exist); the diagnostics are :class:`typing.TypedDict` classes, plain dicts at run time.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal, Protocol, TypedDict, runtime_checkable

import numpy as np

__all__ = [
    "BUILTIN_SOURCES",
    "DEFAULT_DESIGN",
    "DESIGNED_TRACKERS",
    "DESIGNS",
    "DESIGN_SEPARATOR",
    "INPUT_KINDS",
    "INTERVENTION_REASONS",
    "POLICY_ACTION_TYPES",
    "POLICY_NAMES",
    "REPORT_ORDER",
    "TRACKER_NAMES",
    "InputKind",
    "LQRDiagnostics",
    "OfflineDiagnostics",
    "OnlineDiagnostics",
    "Policy",
    "PolicyDiagnostics",
    "Tracker",
    "TrackerDiagnostics",
    "design_label",
    "split_design",
]

TRACKER_NAMES: tuple[str, ...] = ("offline", "offset-offline", "offline-no-am", "online", "lqr", "nominal-mpc")
"""Names of the lower-layer trackers (and of the hierarchical policies built on them)."""

POLICY_NAMES: tuple[str, ...] = (*TRACKER_NAMES, "rl-ppo", "rl-ppo-filtered")
"""Names accepted by :func:`controllers.make`."""

DESIGNS: tuple[str, ...] = ("paper", "project")
"""The designs of the RMPC trackers (:mod:`controllers.rmpc.designs`): the paper's as written, the project's improvements."""

DEFAULT_DESIGN: str = "project"
"""The design ``controllers.make`` builds unless told otherwise."""

DESIGNED_TRACKERS: tuple[str, ...] = ("offline", "offset-offline", "offline-no-am", "online")
"""The trackers with both designs (the paper's four RMPC variants); the others have one."""

DESIGN_SEPARATOR: str = "@"
"""Joins a controller name and a design in a label: ``offline@paper``."""

BUILTIN_SOURCES: tuple[str, ...] = (
    *POLICY_NAMES,
    *(f"{name}{DESIGN_SEPARATOR}{design}" for name in DESIGNED_TRACKERS for design in DESIGNS),
)
"""Every built-in controller, by name and by ``NAME@DESIGN``."""


REPORT_ORDER: tuple[str, ...] = tuple(
    label
    for name in POLICY_NAMES
    for label in ((name, f"{name}{DESIGN_SEPARATOR}paper") if name in DESIGNED_TRACKERS else (name,))
)
"""The order of the built-in controllers in reports: each RMPC's paper design right after its project design."""


def split_design(label: str) -> tuple[str, str | None]:
    """``(name, design)`` of a controller label: ``"offline@paper"`` -> ``("offline", "paper")``, ``"offline"`` ->
    ``("offline", "project")``; ``design`` is ``None`` for a controller without designs (``"lqr"``, any agent).

    :raises ValueError: a ``NAME@DESIGN`` label whose name has no designs or whose design is unknown
    """
    name, sep, design = label.partition(DESIGN_SEPARATOR)
    if not sep:
        return name, DEFAULT_DESIGN if name in DESIGNED_TRACKERS else None
    if name not in DESIGNED_TRACKERS or design not in DESIGNS:
        raise ValueError(
            f"{label!r}: NAME{DESIGN_SEPARATOR}DESIGN takes a name of {', '.join(DESIGNED_TRACKERS)} and a design of "
            f"{', '.join(DESIGNS)}"
        )
    return name, design


def design_label(name: str, design: str | None) -> str:
    """The label of ``name`` in ``design``: the bare name for the default design (or none), ``NAME@DESIGN`` else."""
    return name if design in (None, DEFAULT_DESIGN) else f"{name}{DESIGN_SEPARATOR}{design}"


POLICY_ACTION_TYPES: dict[str, str] = {
    **dict.fromkeys(TRACKER_NAMES, "steering_rate"),
    "offline-no-am": "steering_angle",
    "rl-ppo": "steering_rate",
    "rl-ppo-filtered": "steering_rate",
}
"""The env ``action_type`` each policy commands (the only one its ``reset`` accepts)."""

InputKind = Literal["steering_increment", "steering_angle"]
"""What :meth:`Tracker.control` returns: ``Delta u`` (rad per control period) or ``delta_f`` (rad)."""

INPUT_KINDS: tuple[str, ...] = ("steering_increment", "steering_angle")

INTERVENTION_REASONS: tuple[str, ...] = ("ellipsoid", "road", "clearance")
"""Why a safety filter replaced a step's action (:mod:`controllers.rl.filtered`): it would leave the filter's
level set of the offline table's outermost ellipsoid, the road, or the clearance margin to a road user."""


class TrackerDiagnostics(TypedDict):
    """Keys every tracker sets after :meth:`Tracker.control` (the last step).

    :ivar time_s: wall-clock time of the step (s)
    :ivar input_request: the input the control law asked for, before any clip (rad per period or rad,
        as :meth:`Tracker.control` returns)
    :ivar input_limit: the bound the returned input is clipped to (same unit, > 0)
    :ivar saturated: the input was clipped to its bound
    :ivar outside: the state was outside the region of the guarantee (offline: outside the
        outermost ellipsoid; online: the solve failed)
    :ivar fallback: the input comes from a fallback gain
    """

    time_s: float
    input_request: float
    input_limit: float
    saturated: bool
    outside: bool
    fallback: bool


class OfflineDiagnostics(TrackerDiagnostics):
    """Look-up table trackers (``offline``, ``offset-offline``, ``offline-no-am``).

    :ivar region: index of the smallest ellipsoid holding the state (0 = outermost, -1 = outside all)
    :ivar alpha: interpolation weight between ``K_region`` and ``K_region+1`` (1.0 = none)
    """

    region: int
    alpha: float


class OnlineDiagnostics(TrackerDiagnostics):
    """The online LMI tracker (``online``).

    :ivar status: ``"optimal"``, ``"zero_state"`` or ``"<status>: <error message>"`` of a failed solve
    :ivar gamma: cost bound of the solve (``nan`` when none)
    :ivar solver: the solver that produced the gain (``None`` when no solve succeeded)
    :ivar iterations: its iterations (``None`` when unknown)
    :ivar solver_fallback: why the first solver was replaced by the fallback solver, or ``None``
    """

    status: str
    gamma: float
    solver: str | None
    iterations: int | None
    solver_fallback: str | None


class LQRDiagnostics(TrackerDiagnostics):
    """The LQR baseline (``lqr``): ``status`` is always ``"lqr"``."""

    status: str


class PolicyDiagnostics(TypedDict, total=False):
    """What a policy records about its last :meth:`Policy.act` (keys present depend on the policy).

    Every policy of :func:`controllers.make` sets ``xi``, ``trajectory``, ``planner_time_s`` and
    ``tracker_time_s``; the hierarchical policies add the plan and the tracker's own
    diagnostics prefixed with ``tracker_`` (so ``tracker_time_s`` is the tracker's
    :attr:`TrackerDiagnostics.time_s`); the RL policy adds ``raw_action``, ``saturated``,
    ``outside``, ``fallback``. A batched ``predict`` of a hierarchical policy sets ``batch``,
    one dict per sub-env.

    :ivar xi: the tracker's error state (6,) or (4,), or ``None`` (no tracker)
    :ivar error: the Rajamani error ``[e_y, de_y, e_psi, de_psi, psi_dot_ref]`` (5,)
    :ivar trajectory: the plan tracked (:class:`~controllers.planning.Trajectory`), or ``None``
    :ivar planner_time_s: wall-clock time of the planner step (s)
    :ivar tracker_time_s: wall-clock time of the tracker step (s)
    :ivar replanned: the planner replanned at this step
    :ivar plan_source: ``"apf"`` or ``"quintic"``
    :ivar plan: the planner's diagnostics
    :ivar tracker_output: the tracker's output (rad per period or rad)
    :ivar input_request: what the control law asked for before any clip (the tracker's
        :attr:`TrackerDiagnostics.input_request`; rad per period or rad)
    :ivar input_limit: the bound of that input (same unit)
    :ivar steering_command: the steering rate (rad/s) or angle (rad) commanded before normalization
    :ivar action_clipped: the normalized action was clipped to ``[-1, 1]``
    :ivar raw_action: the RL policy's action before clipping
    :ivar intervened: a safety filter replaced the action (``rl-ppo-filtered``)
    :ivar intervention_reasons: the filter's failed checks, names of :data:`INTERVENTION_REASONS`
    """

    xi: np.ndarray | None
    error: np.ndarray
    trajectory: Any
    planner_time_s: float
    tracker_time_s: float
    replanned: bool
    plan_source: str
    plan: dict[str, Any]
    tracker_output: float
    input_request: float
    input_limit: float
    steering_command: float
    action_clipped: bool
    raw_action: np.ndarray
    saturated: bool
    outside: bool
    fallback: bool
    intervened: bool
    intervention_reasons: tuple[str, ...]
    batch: list[Any]


@runtime_checkable
class Tracker(Protocol):
    """The lower layer: one steering input per control period from the error state.

    :ivar model: ``"augmented"`` (6-state ``xi = [e_y, de_y, e_psi, de_psi, delta, psi_dot_ref]``)
        or ``"tracking"`` (4-state ``xi = [e_y, de_y, e_psi, de_psi]``)
    :ivar input_kind: ``"steering_increment"`` (returns ``Delta u``, rad per period) or
        ``"steering_angle"`` (returns ``delta_f``, rad)
    :ivar diagnostics: the last step's :class:`TrackerDiagnostics` (empty after :meth:`reset`)
    """

    @property
    def model(self) -> str: ...

    @property
    def input_kind(self) -> str: ...

    @property
    def diagnostics(self) -> Mapping[str, Any]: ...

    def control(self, xi: Any) -> float:
        """The input for the error state ``xi`` (m, m/s, rad, rad/s[, rad, rad/s])."""
        ...

    def reset(self) -> None:
        """Forget the episode (diagnostics and any internal state)."""
        ...


@runtime_checkable
class Policy(Protocol):
    """A controller of ``RmpcLaneChange-v0`` acting on its Dict observation only.

    :ivar action_type: the env config ``action_type`` the policy needs
        (``"steering_rate"`` or ``"steering_angle"``)
    :ivar diagnostics: the last step's :class:`PolicyDiagnostics`
    """

    @property
    def action_type(self) -> str: ...

    @property
    def diagnostics(self) -> Mapping[str, Any]: ...

    def reset(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any] | None = None) -> None:
        """Start an episode with the env's ``reset()`` output."""
        ...

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The normalized action, float32 shape (1,) in ``[-1, 1]``, for one observation."""
        ...

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | bool | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """stable-baselines3's ``PolicyPredictor.predict``: ``(actions, state)``."""
        ...
