"""The environment page's tables, from :mod:`rmpc_env.spec`, :mod:`rmpc_env.config` and the env's spaces."""

from __future__ import annotations

import ast
import itertools
import re
from pathlib import Path
from typing import Any

from benchmarks.docs.common import cell_text, number_text, value_text
from benchmarks.report import markdown_table

__all__ = ["INFO_DOCS", "env_values"]


def _attribute_docs(path: Path) -> dict[str, str]:
    """The docstrings of a module's top-level names (the string right after an assignment)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docs: dict[str, str] = {}
    body = tree.body
    for node, after in itertools.pairwise(body):
        target = None
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            target = node.target.id
        elif isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            target = node.targets[0].id
        if (
            target
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[target] = " ".join(after.value.value.split())
    return docs


def _rst_to_md(text: str) -> str:
    """Sphinx roles and double backticks of a docstring as markdown code."""
    text = re.sub(r":(?:class|data|func|meth|mod|attr):`~?([^`]+)`", r"`\1`", text)
    return text.replace("``", "`")


def _listed(doc: str, count: int, what: str) -> list[str]:
    """The ``count`` comma-separated entries after the first ``": "`` of docstring ``doc``.

    :raises ValueError: when the docstring does not list ``count`` entries (it drifted from the names)
    """
    _, sep, rest = doc.partition(": ")
    entries = [e.strip() for e in rest.rstrip(".").split(", ")] if sep else []
    if len(entries) != count:
        raise ValueError(
            f"the docstring of {what} in rmpc_env/spec.py lists {len(entries)} entries, expected {count}: {doc!r}"
        )
    return [_rst_to_md(e) for e in entries]


def _dict_space(env: Any) -> Any:
    """The ``Dict`` observation space of ``env`` (closed after).

    :raises ValueError: the env's observation space is not a ``gymnasium.spaces.Dict``
    """
    from gymnasium import spaces

    space = env.observation_space
    env.close()
    if not isinstance(space, spaces.Dict):
        raise ValueError(f"the env's observation space is {space}, expected a gymnasium.spaces.Dict")
    return space


def _observation_tables() -> dict[str, str]:
    """The observation tables: keys, shapes, features, units (``rmpc_env.spec``) and the space's bounds."""
    import gymnasium as gym
    import numpy as np

    from rmpc_env import spec

    docs = _attribute_docs(Path(spec.__file__))
    space = _dict_space(gym.make(spec.ENV_ID))
    header = ["key", "shape", "index", "feature", "unit", "min", "max"]
    rows: list[list[str]] = []
    units = {
        "ego": _listed(docs["EGO_FEATURES"], len(spec.EGO_FEATURES), "EGO_FEATURES"),
        "objects": _listed(docs["OBJECT_FEATURES"], len(spec.OBJECT_FEATURES), "OBJECT_FEATURES"),
        "v2x": _listed(docs["V2X_FEATURES"], len(spec.V2X_FEATURES), "V2X_FEATURES"),
    }
    enums = {"ego": spec.Ego, "objects": spec.Obj, "v2x": spec.V2X}
    for key, box in space.spaces.items():
        low = np.asarray(box.low, dtype=float)
        high = np.asarray(box.high, dtype=float)
        if key == "objects":  # the bounds of each feature of the rows
            low, high = spec.object_rows(low), spec.object_rows(high)
        if key in enums:
            enum = enums[key]
            for member in enum:
                lo = low[..., int(member)].min()
                hi = high[..., int(member)].max()
                first = member == next(iter(enum))
                rows.append(
                    [
                        f"`{key}`" if first else "",
                        f"{tuple(box.shape)}" if first else "",
                        f"`{enum.__name__}.{member.name}` = {int(member)}",
                        f"`{member.name.lower()}`",
                        units[key][int(member)],
                        number_text(lo),
                        number_text(hi),
                    ]
                )
        else:
            rows.append(
                [
                    f"`{key}`",
                    f"{tuple(box.shape)}",
                    "all",
                    "lane centres, then road edges",
                    "m",
                    number_text(low.min()),
                    number_text(high.max()),
                ]
            )
    normalized = _dict_space(gym.make(spec.ENV_ID, config={"observation_mode": "normalized"}))
    n_rows = []
    for key, box in normalized.spaces.items():
        n_rows.append(
            [f"`{key}`", f"{tuple(box.shape)}", number_text(float(np.min(box.low))), number_text(float(np.max(box.high)))]
        )
    ego_norm = markdown_table(
        ["index", "entry"], [[f"`EgoNormalized.{m.name}` = {int(m)}", f"`{m.name.lower()}`"] for m in spec.EgoNormalized]
    )
    kinds = ", ".join(f"{int(k)} = {k.name.lower()}" for k in spec.Kind)
    return {
        "observation_table": markdown_table(header, rows),
        "observation_keys": ", ".join(f"`{k}`" for k in space.spaces),
        "normalized_table": markdown_table(["key", "shape", "min", "max"], n_rows),
        "normalized_ego_table": ego_norm,
        "object_kinds": kinds,
        "observation_modes": ", ".join(f"`{m}`" for m in spec.OBSERVATION_MODES),
    }


def _config_probe(key: str) -> str:
    """What ``validate_config`` allows for ``key``: the ``must be ...`` of its error on probe values."""
    from rmpc_env.config import default_config, validate_config

    generic = ("be a finite number",)
    for probe in ("\x00not-a-value", 1e12, 10**12, -(10**12), [1e12, 1e12]):
        config = default_config()
        config[key] = probe
        try:
            validate_config(config)
        except ValueError as error:
            match = re.search(r"must (be .*?), got", str(error))
            if match is None or match.group(1) in generic:
                continue
            text = match.group(1).removeprefix("be ")
            return text.removeprefix("in ")
    return "any value"


def _config_tables() -> dict[str, str]:
    """The config and reward tables: defaults, what ``validate_config`` allows, ``CONFIG_DOCS``."""
    from rmpc_env.config import CONFIG_DOCS, default_config
    from rmpc_env.spec import REWARD_TERMS

    defaults = default_config()
    missing = sorted(set(defaults) - set(CONFIG_DOCS))
    extra = sorted(set(CONFIG_DOCS) - set(defaults))
    if missing or extra:
        raise ValueError(f"rmpc_env.config.CONFIG_DOCS drifted from default_config(): undocumented {missing}, unknown {extra}")
    rows = [
        [
            f"`{key}`",
            f"`{value_text(value)}`",
            cell_text(("None or " if value is None else "") + _config_probe(key)),
            cell_text(CONFIG_DOCS[key]),
        ]
        for key, value in defaults.items()
    ]
    reward_rows = [
        [f"`{term}`", f"`{term}_reward`", value_text(defaults[f"{term}_reward"]), _config_probe(f"{term}_reward")]
        for term in REWARD_TERMS
    ]
    return {
        "config_table": markdown_table(["key", "default", "allowed", "meaning"], rows),
        "config_count": str(len(defaults)),
        "reward_table": markdown_table(["term", "weight key", "default weight", "allowed weight"], reward_rows),
        "steering_rate_max": number_text(float(defaults["steering_rate_max"])),
        "steering_angle_max": number_text(float(defaults["steering_angle_max"])),
        "policy_frequency": str(defaults["policy_frequency"]),
        "duration": number_text(float(defaults["duration"])),
    }


INFO_DOCS: dict[str, str] = {
    "time_s": "simulated time since the reset (s)",
    "plant_Cf": "front cornering stiffness of the plant now, per tyre (N/rad)",
    "plant_Cr": "rear cornering stiffness of the plant now, per tyre (N/rad)",
    "road_mu": "road adhesion mu (-)",
    "v2x_warning": "the V2X warning is on",
    "target_lane_y": "y of the target lane centre (m)",
    "crashed": "the ego collided with a road user",
    "offroad": "the ego's centre left the road",
    "pedestrian_visible": "the scenario's pedestrian is visible (in `obs['objects']`)",
    "steering_cmd": "physical command after clipping the action: rad/s or rad per `action_type`",
    "steering_angle_cmd": "steering angle the command asked for at the end of the control period (rad)",
    "steering_rate_cmd": "steering rate the command asked for over the control period (rad/s)",
    "steering_rate_applied": "mean applied steering rate over the control period (rad/s)",
    "action_clipped": "the action was outside [-1, 1] and clipped",
    "rate_limited": "the command asked for more than `steering_rate_max` over the control period",
    "angle_limited": "the command asked for more than `steering_angle_max`",
    "servo_rate_saturated": "the actuator ran at its rate limit at a plant sub-step (internal, not a violation)",
    "servo_angle_saturated": "the angle limit stopped an outward rate at a plant sub-step",
    "steering_angle": "applied front-wheel angle at the end of the step (rad)",
    "lane_change_completed": "the lane change is completed (within `lane_change_tolerance_m`, heading small)",
    "min_distance_m": "smallest true-shape clearance to any road user over the step's frames (m; 0 on contact)",
    "lateral_acceleration_mps2": "body-frame lateral acceleration a_y = dvy/dt + vx r at the end of the step (m/s^2)",
    "ego_speed_mps": "the ego's longitudinal speed vx at the end of the step (m/s); constant unless `ego_speed_control='idm'`",
    "longitudinal_acceleration_mps2": "the longitudinal acceleration the ego held over the step's last frame (m/s^2); "
    "0 at constant speed",
    "scenario": "the scenario's name",
    "rewards": "the reward terms, each in [0, 1] (names: `rmpc_env.spec.REWARD_TERMS`)",
    "is_success": "lane change completed, no crash, on the road",
    "control": "the settings a controller is designed for (table below)",
}
"""Meaning of each key of the env's ``info`` (the env docstring's Info section, in one line each);
the generator fails when the env emits a key not listed here, or stops emitting a listed one."""


def _info_tables() -> dict[str, str]:
    """The ``info`` and ``info['control']`` tables, from a reset and a step of the default env."""
    import gymnasium as gym
    import numpy as np

    from rmpc_env import spec
    from rmpc_env.config import default_config
    from rmpc_env.env import control_settings

    env = gym.make(spec.ENV_ID)
    _, reset_info = env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    env.close()
    keys = list(dict.fromkeys([*reset_info, *info]))
    undocumented = sorted(set(keys) - set(INFO_DOCS))
    gone = sorted(set(INFO_DOCS) - set(keys))
    if undocumented or gone:
        raise ValueError(
            f"benchmarks.docs.INFO_DOCS drifted from the env's info: undocumented {undocumented}, no longer emitted {gone}"
        )
    rows = [[f"`{key}`", type(info[key]).__name__, cell_text(INFO_DOCS[key])] for key in keys]
    docs = _attribute_docs(Path(spec.__file__))
    meanings = _listed(docs["CONTROL_SETTINGS"], len(spec.CONTROL_SETTINGS), "CONTROL_SETTINGS")
    settings = control_settings(default_config())
    control_rows = [
        [f"`{key}`", cell_text(meaning), f"`{value_text(settings[key])}`"]
        for key, meaning in zip(spec.CONTROL_SETTINGS, meanings, strict=True)
    ]
    return {
        "info_table": markdown_table(["key", "type", "meaning"], rows),
        "control_table": markdown_table(["key", "meaning", "default env"], control_rows),
        "action_types": ", ".join(f"`{a}`" for a in spec.ACTION_TYPES),
        "env_id": f"`{spec.ENV_ID}`",
    }


def env_values() -> dict[str, str]:
    """Every placeholder value of ``docs/templates/env.md``."""
    return {**_observation_tables(), **_config_tables(), **_info_tables()}
