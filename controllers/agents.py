"""Any agent as a policy of RmpcLaneChange-v0: a built-in name, an SB3 model file or ``module:callable``.

:func:`load_policy` takes one *source*:

- a built-in controller name (:data:`controllers.POLICY_NAMES`, or ``NAME@DESIGN``:
  :data:`controllers.base.BUILTIN_SOURCES`): ``controllers.make(name)``;
- the path of a stable-baselines3 model ``.zip`` (PPO, SAC, TD3, A2C, DDPG; continuous action,
  on the env's Dict observation or on its flattened form):
  :class:`controllers.rl.external.SB3Policy`, with optional ``VecNormalize`` statistics; a model of
  ``rmpc-train-rl`` (its zip carries its statistics and observation layout,
  :func:`controllers.rl.policy.is_trained_model`) is loaded as ``rl-ppo`` is, by
  :class:`controllers.rl.policy.RLPolicy`, on the physical observation;
- ``package.module:callable``: the callable is imported and called with the options; it must
  return an object with the interface of :class:`controllers.base.Policy` (``action_type``,
  ``diagnostics``, ``reset``, ``act``, ``predict``).

:class:`AgentSpec` is that source with the label it is reported under (``label=source`` on
the ``rmpc-bench`` command line, :func:`parse_agent`): plain strings, so benchmark tasks
carry it to worker processes, which load the policy again with :func:`load_agent`. A policy
may define ``check_spaces(observation_space, action_space)``: the benchmark calls it with
the env's spaces before ``reset`` (:class:`~controllers.rl.external.SB3Policy` refuses spaces
it was not trained on).

Each agent drives the env in the observation it was trained on (:attr:`AgentSpec.observation_mode`):
the built-in controllers the physical one; an SB3 model the mode its zip's observation space
reveals (:func:`with_observation_mode`: physical or normalized, the Dict or its flattened form,
which :class:`~controllers.rl.external.SB3Policy` computes itself); a ``module:callable``'s policy
the ``observation_mode`` attribute it declares (default ``"physical"``, :func:`with_policy_settings`).

Model files are data: an SB3 zip or ``VecNormalize`` file is loaded without unpickling anything
(:mod:`controllers.rl.loading`) unless the agent is given ``allow_pickle=True``
(``rmpc-bench run --allow-pickle``), which warns that the file can run code.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controllers.base import BUILTIN_SOURCES, POLICY_ACTION_TYPES, Policy, split_design
from rmpc_env.spec import ACTION_TYPES, OBSERVATION_MODES

__all__ = [
    "AGENT_KINDS",
    "LABEL_PATTERN",
    "AgentSpec",
    "agent_kind",
    "check_labels",
    "check_vecnormalize_labels",
    "describe_agent",
    "load_agent",
    "load_policy",
    "parse_agent",
    "with_observation_mode",
    "with_policy_settings",
]

AGENT_KINDS: tuple[str, ...] = ("builtin", "sb3", "callable")
"""What a source names: a built-in controller, an SB3 model file, a ``module:callable``."""

LABEL_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+@-]{0,63}")
"""A report label: letters, digits, ``. _ + @ -`` (it names files, e.g. videos), at most 64 characters."""

_CALLABLE = re.compile(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*")
_SOURCES = "a built-in controller name ({names}), the path of a stable-baselines3 model .zip, or module:callable"


def _is_trained_model(source: str) -> bool:
    """Whether ``source`` is a model file of ``rmpc-train-rl`` (:func:`controllers.rl.policy.is_trained_model`)."""
    from controllers.rl.policy import is_trained_model

    return is_trained_model(source)


def _sources_text() -> str:
    return _SOURCES.format(names=", ".join(BUILTIN_SOURCES))


def agent_kind(source: str) -> str:
    """The kind (one of :data:`AGENT_KINDS`) of ``source``.

    :raises ValueError: ``source`` is none of them
    """
    if source in BUILTIN_SOURCES:
        return "builtin"
    if source.lower().endswith(".zip") or Path(source).is_file():
        return "sb3"
    if _CALLABLE.fullmatch(source):
        return "callable"
    raise ValueError(f"agent {source!r} is not {_sources_text()}")


@dataclass(frozen=True)
class AgentSpec:
    """An agent to benchmark, as plain strings.

    :param label: the name of its records and report rows (:data:`LABEL_PATTERN`)
    :param source: see :func:`load_policy`
    :param vecnormalize: path of the ``VecNormalize`` statistics of an SB3 model, or ``None``
    :param action_type: the env ``action_type`` the agent commands (one of ``rmpc_env.spec.ACTION_TYPES``)
    :param allow_pickle: unpickle its model / statistics files (they can run code; only for trusted files)
    :param observation_mode: the env ``observation_mode`` the agent acts on (one of ``rmpc_env.spec.OBSERVATION_MODES``);
        the benchmark builds its env in that mode unless the run's env config sets one
    :param source_as_given: ``source`` as the user wrote it (a model file's path before it was made absolute), or ``None``
    """

    label: str
    source: str
    vecnormalize: str | None = None
    action_type: str = "steering_rate"
    allow_pickle: bool = False
    observation_mode: str = OBSERVATION_MODES[0]
    source_as_given: str | None = None

    def __post_init__(self) -> None:
        if self.observation_mode not in OBSERVATION_MODES:
            raise ValueError(
                f"agent {self.label!r}: observation_mode {self.observation_mode!r} is not one of the env's "
                f"{', '.join(OBSERVATION_MODES)}"
            )

    @property
    def kind(self) -> str:
        """One of :data:`AGENT_KINDS`."""
        return agent_kind(self.source)

    @property
    def is_plain_builtin(self) -> bool:
        """A built-in controller under its own name (made by ``controllers.make`` as before, nothing to load)."""
        return self.kind == "builtin" and self.label == self.source


def _check_label(label: str, source: str) -> str:
    if not LABEL_PATTERN.fullmatch(label):
        raise ValueError(
            f"label {label!r} of agent {source!r} is not valid: use 1 to 64 letters, digits, '.', '_', '+', '@', '-' "
            "(not starting with a punctuation mark)"
        )
    if label in BUILTIN_SOURCES and label != source:
        raise ValueError(
            f"label {label!r} of agent {source!r} is a built-in controller name; choose another one with LABEL={source}"
        )
    return label


def parse_agent(text: str, vecnormalize: str | os.PathLike | None = None, allow_pickle: bool = False) -> AgentSpec:
    """The :class:`AgentSpec` of ``[LABEL=]SOURCE`` (the default label: the name itself, the file stem, the callable's name).

    The text before the first ``=`` is the label unless it holds ``/`` or ``:`` (then the whole
    text is the source). A file path is made absolute (worker processes may run elsewhere).

    :param allow_pickle: let an SB3 agent's files be unpickled (see :func:`load_policy`)
    :raises ValueError: an invalid label or source (naming it)
    """
    label, sep, source = text.partition("=")
    if not sep or any(mark in label for mark in ("/", os.sep, ":")):  # no label: a path or callable holding "="
        label, source = "", text
    kind = agent_kind(source)
    given = source
    if kind == "sb3":
        source = str(Path(source).expanduser().resolve())
        default = Path(source).stem
    elif kind == "callable":
        default = source.rpartition(":")[2].rpartition(".")[2]
    else:
        default = source
    label = _check_label(label or default, source)
    if vecnormalize is not None and kind != "sb3":
        raise ValueError(f"agent {label!r} ({source}) is not a stable-baselines3 model: it takes no VecNormalize statistics")
    action_type = POLICY_ACTION_TYPES[split_design(source)[0]] if kind == "builtin" else "steering_rate"
    normalizer = str(Path(vecnormalize).expanduser().resolve()) if vecnormalize is not None else None
    return AgentSpec(
        label=label,
        source=source,
        vecnormalize=normalizer,
        action_type=action_type,
        allow_pickle=bool(allow_pickle) and kind == "sb3",
        source_as_given=given if given != source else None,
    )


def _import_callable(source: str) -> Any:
    module_name, _, attribute = source.partition(":")
    try:
        target: Any = importlib.import_module(module_name)
    except (Exception, SystemExit) as error:  # ImportError, SyntaxError, whatever the module raises on import
        raise ValueError(
            f"agent {source!r}: module {module_name!r} cannot be imported ({type(error).__name__}: {error})"
        ) from None
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise ValueError(f"agent {source!r}: {module_name!r} has no attribute {attribute!r}")
        target = getattr(target, part)
    if not callable(target):
        raise ValueError(f"agent {source!r}: {attribute!r} is a {type(target).__name__}, not a callable")
    return target


def _checked_policy(source: str, policy: Any) -> Policy:
    """``policy`` if it has the interface of :class:`controllers.base.Policy`, else a ValueError naming ``source``."""
    missing = [name for name in ("action_type", "diagnostics", "reset", "act", "predict") if not hasattr(policy, name)]
    not_callable = [
        name for name in ("reset", "act", "predict") if name not in missing and not callable(getattr(policy, name))
    ]
    if missing or not_callable or not isinstance(policy, Policy):
        problems = ([f"lacks {missing}"] if missing else []) + ([f"{not_callable} not callable"] if not_callable else [])
        raise ValueError(
            f"agent {source!r} returned a {type(policy).__name__}, not a policy ({'; '.join(problems)}): it must have "
            "action_type, diagnostics, reset(obs, info), act(obs) and predict(obs, ...) (controllers.base.Policy)"
        )
    if policy.action_type not in ACTION_TYPES:
        raise ValueError(
            f"agent {source!r}: action_type {policy.action_type!r} is not one of the env's {', '.join(ACTION_TYPES)}"
        )
    return policy


def load_policy(
    source: str, vecnormalize: str | os.PathLike | None = None, *, allow_pickle: bool = False, **options: Any
) -> Policy:
    """Build the policy ``source`` names (see the module docstring).

    :param source: a built-in name, an SB3 model ``.zip`` path or ``module:callable``
    :param vecnormalize: ``VecNormalize`` statistics of an SB3 model: their JSON export
        (:func:`controllers.rl.loading.load_normalizer`), or with ``allow_pickle`` the ``VecNormalize.save`` pickle
    :param allow_pickle: unpickle an SB3 model's pickled fields and a pickled ``VecNormalize`` (warned:
        the files can run any code they hold); by default nothing is unpickled
    :param options: keyword arguments of ``controllers.make`` / :class:`~controllers.rl.external.SB3Policy`
        (``action_type``, ``control``, ``deterministic``, ``observation_space``, ``action_space``) / the callable
    :raises FileNotFoundError: a file does not exist
    :raises controllers.rl.loading.PickleRefused: a file needs unpickling and ``allow_pickle`` is false
    :raises ValueError: the source is not a usable agent, naming it and why
    """
    kind = agent_kind(source)
    if vecnormalize is not None and kind != "sb3":
        raise ValueError(f"agent {source!r} is not a stable-baselines3 model: it takes no VecNormalize statistics")
    if kind == "builtin":
        from controllers import make

        if allow_pickle and source == "rl-ppo":
            options = {**options, "allow_pickle": True}
        return make(source, **options)
    if kind == "sb3" and _is_trained_model(source):
        from controllers.rl.policy import RLPolicy

        if vecnormalize is not None:
            raise ValueError(
                f"agent {source!r} is a model of rmpc-train-rl, which carries its own normalization statistics: "
                "it takes no VecNormalize statistics"
            )
        unknown = sorted(set(options) - {"deterministic", "control"})
        if unknown:
            raise ValueError(
                f"agent {source!r} (an rmpc-train-rl model) takes the options deterministic and control, not {unknown}"
            )
        return RLPolicy(source, allow_pickle=allow_pickle, **options)
    if kind == "sb3":
        from controllers.rl.external import SB3Policy

        return SB3Policy(source, vecnormalize=vecnormalize, allow_pickle=allow_pickle, **options)
    factory = _import_callable(source)
    try:
        policy = factory(**options)
    except (Exception, SystemExit) as error:
        raise ValueError(f"agent {source!r} raised {error!r} when called") from None
    return _checked_policy(source, policy)


def load_agent(spec: AgentSpec, env: Any = None, **options: Any) -> Policy:
    """:func:`load_policy` of ``spec``; an SB3 model is given ``spec.action_type`` and the spaces of ``env``.

    :param env: the env the agent will drive (an SB3 model's spaces are its spaces; default: the default env's)
    :raises ValueError: as :func:`load_policy`, or the policy commands another action type than ``spec``'s
    """
    if spec.kind == "sb3" and not _is_trained_model(spec.source):
        options = {"action_type": spec.action_type, **options}
        if env is not None:  # the env of the agent's observation_mode (benchmarks.harness.make_env)
            options.update(observation_space=env.observation_space, action_space=env.action_space)
    policy = load_policy(spec.source, spec.vecnormalize, allow_pickle=spec.allow_pickle, **options)
    if policy.action_type != spec.action_type:
        raise ValueError(f"agent {spec.label!r} commands {policy.action_type!r}, its spec says {spec.action_type!r}")
    return policy


def _sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def describe_agent(spec: AgentSpec, policy: Policy | None = None) -> dict[str, Any]:
    """Provenance of an agent for ``run.json``: source, kind, action type, files and their SHA-256.

    :param policy: the loaded policy (adds an SB3 model's algorithm and observation form)
    """
    info: dict[str, Any] = dataclasses.asdict(spec) | {"kind": spec.kind}
    if spec.kind == "sb3":
        info["sha256"] = _sha256(spec.source)
        info["algorithm"] = getattr(policy, "algorithm", None)
        info["observation"] = getattr(policy, "observation", None)
    if spec.vecnormalize is not None:
        info["vecnormalize_sha256"] = _sha256(spec.vecnormalize)
    return info


def with_policy_settings(spec: AgentSpec, policy: Policy) -> AgentSpec:
    """``spec`` with the action type ``policy`` commands and, if it declares one, the ``observation_mode`` it acts on
    (known only once a callable's policy is built).

    :raises ValueError: a declared ``observation_mode`` that is not one of the env's
    """
    mode = getattr(policy, "observation_mode", None)
    if mode is None or spec.kind == "sb3":  # an SB3 model's mode is its file's (with_observation_mode)
        mode = spec.observation_mode
    if mode not in OBSERVATION_MODES:
        raise ValueError(
            f"agent {spec.label!r} ({spec.source}): its policy's observation_mode {mode!r} is not one of the env's "
            f"{', '.join(OBSERVATION_MODES)}"
        )
    return dataclasses.replace(spec, action_type=str(policy.action_type), observation_mode=str(mode))


def with_observation_mode(spec: AgentSpec, env_config: Mapping[str, Any] | None = None) -> AgentSpec:
    """``spec`` with the observation mode its agent was trained on, for the env of ``env_config``.

    An SB3 model's is the mode whose observation its zip's observation space is
    (:func:`controllers.rl.external.trained_observation_mode`); an ``observation_mode`` in ``env_config`` is the
    run's choice for every agent and is kept; any other agent keeps ``spec``'s.

    :raises ValueError: the model fits no mode of ``env_config`` (naming what differs), or its file does not tell
    :raises MissingExtraError: stable-baselines3 is not installed (the ``rl`` extra)
    """
    if spec.kind != "sb3" or (env_config and "observation_mode" in env_config) or _is_trained_model(spec.source):
        return spec  # an rmpc-train-rl model acts on the physical observation, as rl-ppo
    from rmpc_env._optional import require

    require("stable_baselines3", "rl", f"the stable-baselines3 model {spec.source}")  # named before the file is judged
    from controllers.rl.external import trained_observation_mode

    mode = trained_observation_mode(spec.source, {**dict(env_config or {}), "action_type": spec.action_type})
    if mode is None:
        raise ValueError(
            f"agent {spec.label!r}: {spec.source} does not show its observation space readably, so the observation_mode "
            "it was trained on is unknown; set it with --env observation_mode=... (physical or normalized)"
        )
    return dataclasses.replace(spec, observation_mode=mode)


def check_labels(specs: Iterable[AgentSpec]) -> None:
    """Raise a ValueError naming the first label used twice."""
    seen: dict[str, str] = {}
    for spec in specs:
        if spec.label in seen:
            raise ValueError(
                f"label {spec.label!r} is used by {seen[spec.label]!r} and {spec.source!r}; name them apart with LABEL=SOURCE"
            )
        seen[spec.label] = spec.source


def check_vecnormalize_labels(items: Mapping[str, str], specs: Iterable[AgentSpec]) -> None:
    """Raise a ValueError if a ``--vecnormalize LABEL=PATH`` names no SB3 agent."""
    sb3 = {spec.label for spec in specs if spec.kind == "sb3"}
    for label in items:
        if label not in sb3:
            raise ValueError(
                f"--vecnormalize {label}=...: no stable-baselines3 agent has the label {label!r}; "
                f"the SB3 agents are {sorted(sb3) or '(none)'}"
            )
