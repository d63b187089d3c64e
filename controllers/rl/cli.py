"""The console script ``rmpc-train-rl``: train the PPO baseline (:func:`controllers.rl.train`).

Every option's default is the :class:`~controllers.rl.train.TrainConfig` default, except
``--final-eval-episodes`` (:data:`CLI_FINAL_EVAL_EPISODES`: a command-line run evaluates the
final policy; the library call does not unless asked).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

from controllers.rl.common import range_text
from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M
from controllers.rl.train import ALGORITHMS, LEARNING_RATE_SCHEDULES, TrainConfig, train
from rmpc_env._optional import MissingExtraError
from rmpc_env.config import ROAD_MU_RANGE, default_config, validate_config
from rmpc_env.progress import progress_lines
from rmpc_env.settings import in_range
from rmpc_env.spec import SCENARIOS

__all__ = ["CLI_FINAL_EVAL_EPISODES", "SHAPING_OPTIONS", "ShapingOption", "main", "parser"]

CLI_FINAL_EVAL_EPISODES = 50
"""Default of ``--final-eval-episodes``: episodes per (scenario, mu) of the final evaluation."""


def _integer(minimum: int):
    """An argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"invalid value {text!r}: expected an integer >= {minimum}")
        return value

    return parse


def _number(lo: float, hi: float = math.inf, lo_open: bool = False, hi_open: bool = False):
    """An argparse type: a finite number in ``[lo, hi]`` (``(lo`` if ``lo_open``, ``hi)`` if ``hi_open``)."""
    bounds = range_text(lo, hi, lo_open, hi_open)

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not in_range(value, lo, hi, lo_open, hi_open):
            raise argparse.ArgumentTypeError(f"invalid value {text!r}: expected a finite number {bounds}")
        return value

    return parse


class ShapingOption(NamedTuple):
    """The command-line option of one reward-term field."""

    flag: str
    parse: Callable[[str], float]
    """the argparse type (its range check)"""
    help: str


SHAPING_OPTIONS: Mapping[str, ShapingOption] = {
    "prewarning_penalty": ShapingOption(
        "--prewarning-penalty",
        _number(0.0),
        "weight of the RL-side penalty on leaving the ego lane before the V2X warning, 0 = off",
    ),
    "clearance_penalty": ShapingOption(
        "--clearance-penalty",
        _number(0.0),
        "RL-side penalty per step at contact, falling linearly to 0 at --clearance-margin, 0 = off",
    ),
    "clearance_margin_m": ShapingOption(
        "--clearance-margin",
        _number(0.0, lo_open=True),
        "clearance (m) to every road user from which on the clearance penalty is 0",
    ),
    "rear_approach_penalty": ShapingOption(
        "--rear-approach-penalty",
        _number(0.0),
        "RL-side penalty per step for being in the target lane when the road user behind reaches the ego, "
        "falling linearly to 0 at --rear-approach-time-gap, 0 = off",
    ),
    "rear_approach_time_gap_s": ShapingOption(
        "--rear-approach-time-gap",
        _number(0.0, lo_open=True),
        "time gap (s) from which on the rear approach penalty is 0",
    ),
    "pedestrian_approach_penalty": ShapingOption(
        "--pedestrian-approach-penalty",
        _number(0.0),
        "RL-side penalty per step for heading for a pedestrian ahead when the ego reaches it, "
        "falling linearly to 0 at --pedestrian-approach-time-gap, 0 = off",
    ),
    "pedestrian_approach_time_gap_s": ShapingOption(
        "--pedestrian-approach-time-gap",
        _number(0.0, lo_open=True),
        "time gap (s) from which on the pedestrian approach penalty is 0",
    ),
    "road_edge_penalty": ShapingOption(
        "--road-edge-penalty",
        _number(0.0),
        "RL-side penalty per step with the ego's body at a road edge, falling linearly to 0 at "
        "--road-edge-margin inside the road, 0 = off",
    ),
    "road_edge_margin_m": ShapingOption(
        "--road-edge-margin",
        _number(0.0, lo_open=True),
        "distance (m) of the ego's body to a road edge from which on the road edge penalty is 0",
    ),
    "friction_use_penalty": ShapingOption(
        "--friction-use-penalty",
        _number(0.0),
        "RL-side penalty per step with the lateral acceleration at the friction limit road_mu * g, falling "
        "linearly to 0 at --friction-use-threshold of it, 0 = off",
    ),
    "friction_use_threshold": ShapingOption(
        "--friction-use-threshold",
        _number(0.0, 1.0, lo_open=True, hi_open=True),
        "share of the friction limit from which on the friction use penalty is charged",
    ),
}
"""The options of the RL-side reward terms, per :class:`~controllers.rl.wrappers.RewardShaping` field (the
default of each is :class:`TrainConfig`'s)."""


def _json_object(text: str) -> dict:
    """An argparse type: a JSON object (the env config)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"invalid JSON {text!r}: {error}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"invalid env config {text!r}: expected a JSON object such as '{{\"kappa\": 1.5}}'")
    return value


def parser() -> argparse.ArgumentParser:
    """The argument parser of ``rmpc-train-rl``."""
    d = TrainConfig()
    p = argparse.ArgumentParser(
        prog="rmpc-train-rl", description="Train the RL lane-change baseline (PPO or SAC) on RmpcLaneChange-v0."
    )
    p.add_argument("--algorithm", choices=ALGORITHMS, default=d.algorithm, help="default %(default)s")
    p.add_argument(
        "--total-timesteps", type=_integer(1), default=d.total_timesteps, help="env steps over all envs (default %(default)s)"
    )
    p.add_argument(
        "--n-envs", type=_integer(1), default=d.n_envs, help="parallel envs, SubprocVecEnv if > 1 (default %(default)s)"
    )
    p.add_argument("--seed", type=_integer(0), default=d.seed)
    p.add_argument("--output-dir", default=str(d.output_dir), help="output directory (default %(default)s)")
    p.add_argument("--scenarios", nargs="+", default=list(d.scenarios), choices=SCENARIOS)
    p.add_argument("--road-mus", nargs="+", type=_number(*ROAD_MU_RANGE), default=list(d.road_mus))
    p.add_argument(
        "--env-config",
        type=_json_object,
        default=d.env_config,
        help=f"extra env configuration as JSON (default {json.dumps(d.env_config)})",
    )
    p.add_argument(
        "--warning-time",
        type=_number(0.0),
        nargs=2,
        default=list(d.warning_time_s or ()),
        metavar=("LOW", "HIGH"),
        help="range of the per-episode V2X warning time (s) (default %(default)s)",
    )
    p.add_argument("--env-warning-time", action="store_true", help="keep the env's own warning time instead")
    for field, option in SHAPING_OPTIONS.items():
        p.add_argument(
            option.flag,
            dest=field,  # the TrainConfig field, for config_from_args
            metavar=option.flag.removeprefix("--").replace("-", "_").upper(),  # the flag's, not the field's
            type=option.parse,
            default=getattr(d, field),
            help=f"{option.help} (default %(default)s)",
        )
    p.add_argument("--n-steps", type=_integer(1), default=d.n_steps, help="rollout length per env (default %(default)s)")
    p.add_argument("--batch-size", type=_integer(1), default=d.batch_size)
    p.add_argument("--n-epochs", type=_integer(1), default=d.n_epochs)
    p.add_argument("--learning-rate", type=_number(0.0, lo_open=True), default=d.learning_rate)
    p.add_argument(
        "--learning-rate-schedule",
        choices=LEARNING_RATE_SCHEDULES,
        default=d.learning_rate_schedule,
        help="constant, or linear from --learning-rate to 0 at the end (default %(default)s)",
    )
    p.add_argument("--gamma", type=_number(0.0, 1.0, lo_open=True), default=d.gamma)
    p.add_argument("--gae-lambda", type=_number(0.0, 1.0), default=d.gae_lambda)
    p.add_argument("--clip-range", type=_number(0.0, lo_open=True), default=d.clip_range)
    p.add_argument("--ent-coef", type=_number(0.0), default=d.ent_coef, help="PPO entropy coefficient")
    p.add_argument("--buffer-size", type=_integer(1), default=d.buffer_size, help="SAC replay buffer (default %(default)s)")
    p.add_argument("--learning-starts", type=_integer(0), default=d.learning_starts, help="SAC (default %(default)s)")
    p.add_argument("--tau", type=_number(0.0, 1.0, lo_open=True), default=d.tau, help="SAC (default %(default)s)")
    p.add_argument("--train-freq", type=_integer(1), default=d.train_freq, help="SAC (default %(default)s)")
    p.add_argument("--gradient-steps", type=_integer(1), default=d.gradient_steps, help="SAC (default %(default)s)")
    p.add_argument(
        "--net-arch", type=_integer(1), nargs="+", default=list(d.net_arch), help="hidden layer sizes (default %(default)s)"
    )
    p.add_argument("--eval-freq", type=_integer(0), default=d.eval_freq, help="env steps between evaluations, 0 = off")
    p.add_argument("--eval-episodes", type=_integer(1), default=d.n_eval_episodes, help="episodes per evaluation")
    p.add_argument(
        "--checkpoint-freq", type=_integer(0), default=d.checkpoint_freq, help="env steps between checkpoints, 0 = off"
    )
    p.add_argument(
        "--final-eval-episodes",
        type=_integer(0),
        default=CLI_FINAL_EVAL_EPISODES,
        help="episodes per (scenario, mu) in the final evaluation, 0 = off (default %(default)s)",
    )
    p.add_argument("--tensorboard", action="store_true", help="write TensorBoard logs to OUTPUT_DIR/tb")
    p.add_argument(
        "--no-progress-bar",
        action="store_true",
        help="no progress bar and no progress lines on stderr (numba kernels compiled, offline tables built)",
    )
    p.add_argument("--verbose", type=int, choices=(0, 1, 2), default=d.verbose)
    return p


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`TrainConfig` of parsed ``rmpc-train-rl`` arguments."""
    return TrainConfig(
        total_timesteps=args.total_timesteps,
        n_envs=args.n_envs,
        seed=args.seed,
        output_dir=args.output_dir,
        scenarios=tuple(args.scenarios),
        road_mus=tuple(args.road_mus),
        env_config=args.env_config,
        warning_time_s=None if args.env_warning_time else tuple(args.warning_time),
        **{field: getattr(args, field) for field in SHAPING_OPTIONS},
        algorithm=args.algorithm,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        learning_rate=args.learning_rate,
        learning_rate_schedule=args.learning_rate_schedule,
        gamma=args.gamma,
        gae_lambda=args.gae_lambda,
        clip_range=args.clip_range,
        ent_coef=args.ent_coef,
        buffer_size=args.buffer_size,
        learning_starts=args.learning_starts,
        tau=args.tau,
        train_freq=args.train_freq,
        gradient_steps=args.gradient_steps,
        net_arch=tuple(args.net_arch),
        eval_freq=args.eval_freq,
        n_eval_episodes=args.eval_episodes,
        checkpoint_freq=args.checkpoint_freq,
        tensorboard=args.tensorboard,
        progress_bar=not args.no_progress_bar,
        final_eval_episodes=args.final_eval_episodes,
        verbose=args.verbose,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rmpc-train-rl``."""
    p = parser()
    try:
        args = p.parse_args(argv)
    except SystemExit as exit_:  # an argparse refusal (exit 2) or --help (exit 0)
        return int(exit_.code or 0)
    command = shlex.join(["rmpc-train-rl", *(sys.argv[1:] if argv is None else argv)])
    try:
        config = config_from_args(args)
        validate_config({**default_config(), **(config.env_config or {})})  # the env's refusal, naming the key
    except ValueError as error:  # what the options' own types cannot refuse (a combination, the env config)
        print(f"{p.prog}: error: {error}", file=sys.stderr)
        return 2
    try:
        with progress_lines(not args.no_progress_bar):
            result = train(config, command=command)
    except MissingExtraError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"{p.prog}: error: cannot write the outputs to {args.output_dir}: {error}", file=sys.stderr)
        return 1
    path, metadata = result.path, result.metadata
    print(
        f"saved {path} ({path.stat().st_size / 1e6:.2f} MB) after {metadata['total_timesteps']} steps "
        f"in {metadata['training_time_s']:.0f} s ({metadata['steps_per_s']:.0f} steps/s)"
    )
    for row in metadata.get("evaluation", []):
        print(
            f"  {row['scenario']:<10} mu={row['road_mu']:.1f}  success {row['success_rate']:.0%}  "
            f"collision {row['collision_rate']:.0%}  off-road {row['offroad_rate']:.0%}  "
            f"input-limit {row['input_limit_rate']:.0%} of episodes, {row['input_limit_step_rate']:.1%} of steps  "
            f"clearance >= {CLEARANCE_THRESHOLD_M} m {row['clearance_ok_rate']:.0%} (min {row['min_clearance_m']:.2f} m)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
