"""The README's picture: one captioned frame of the ``unexpected`` scenario, rendered by the env.

``python -m benchmarks.studies.hero_image`` plays ``unexpected`` (``road_mu`` 0.5, seed 0) with the
``offline`` policy, renders every step with ``render_mode="rgb_array"`` (offscreen, no display
needed; set ``XDG_RUNTIME_DIR`` to a writable directory on a headless machine) and writes the
frame ``--after`` seconds after the pedestrian became visible, captioned as the benchmark's videos
(:func:`benchmarks.video.draw_caption`), to ``docs/assets/unexpected.png``. Needs the ``media``
extra (pillow).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np

import controllers
import rmpc_env  # noqa: F401  (registers RmpcLaneChange-v0)
from benchmarks.video import caption_lines, draw_caption

__all__ = ["DEFAULT_OUT", "hero_frame", "main"]

DEFAULT_OUT = Path("docs") / "assets" / "unexpected.png"
"""Where :func:`main` writes the frame, relative to the working directory."""


VIEW: dict[str, object] = {"screen_width": 1000, "screen_height": 250, "scaling": 9.0, "centering_position": [0.3, 0.5]}
"""Viewer settings of the frame (closer than the env's default view, so the pedestrian shows)."""


def hero_frame(controller: str = "offline", mu: float = 0.5, seed: int = 0, after_s: float = 1.0) -> tuple[np.ndarray, float]:
    """Play one ``unexpected`` episode and return ``(frame, time_s)``.

    :param controller: a name of :func:`controllers.make`
    :param mu: road adhesion ``road_mu``
    :param seed: the episode's seed
    :param after_s: the frame is the first one at least this long after the pedestrian became
        visible (s); the last frame if the episode ends before
    :return: the ``(H, W, 3)`` uint8 frame, captioned, and its env time (s)
    """
    env = gym.make(
        "RmpcLaneChange-v0",
        render_mode="rgb_array",
        config={"scenario": "unexpected", "road_mu": mu, "offscreen_rendering": True, **VIEW},
    )
    try:
        policy = controllers.make(controller)
        obs, info = env.reset(seed=seed)
        policy.reset(obs, info)
        seen_at: float | None = None
        frame = np.asarray(env.render())
        time_s = float(info["time_s"])
        done = False
        while not done:
            obs, _reward, terminated, truncated, info = env.step(policy.act(obs))
            done = terminated or truncated
            time_s = float(info["time_s"])
            frame = np.asarray(env.render())
            if seen_at is None and info["pedestrian_visible"]:
                seen_at = time_s
            if seen_at is not None and time_s >= seen_at + after_s:
                break
    finally:
        env.close()
    return draw_caption(frame, caption_lines(controller, "unexpected", mu, time_s)), time_s


def main(argv: Sequence[str] | None = None) -> int:
    """Write the frame as PNG and print its path, size and env time."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.studies.hero_image", description=__doc__)
    parser.add_argument("--controller", default="offline")
    parser.add_argument("--mu", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--after", type=float, default=1.0, help="seconds after the pedestrian appears")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    from PIL import Image

    frame, time_s = hero_frame(args.controller, args.mu, args.seed, args.after)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(frame).save(args.out, optimize=True)
    print(f"{args.out}: {frame.shape[1]} x {frame.shape[0]} px, t = {time_s:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
