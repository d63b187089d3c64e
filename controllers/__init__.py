"""Controllers for RmpcLaneChange-v0: APF planner, LMI robust MPC trackers, policies, RL.

``make(name, **options)`` returns a policy acting on the env's observation;
``make_tracker(name, **options)`` returns a lower-layer tracker acting on an error state.
"""

from __future__ import annotations

from typing import Any

__all__ = ["POLICY_NAMES", "TRACKER_NAMES", "make", "make_tracker"]

TRACKER_NAMES: tuple[str, ...] = ("offline", "offset-offline", "offline-no-am", "online", "lqr")
"""Names of the lower-layer trackers (and of the hierarchical policies built on them)."""

POLICY_NAMES: tuple[str, ...] = TRACKER_NAMES + ("rl-ppo",)
"""Names accepted by :func:`make`."""


def make_tracker(name: str, **options: Any):
    """Build the tracker ``name`` (one of :data:`TRACKER_NAMES`)."""
    from controllers.trackers import make_tracker as _make_tracker

    return _make_tracker(name, **options)


def make(name: str, **options: Any):
    """Build the policy ``name`` (one of :data:`POLICY_NAMES`) for RmpcLaneChange-v0."""
    if name == "rl-ppo":
        from controllers.rl import RLPolicy

        return RLPolicy(**options)
    if name not in TRACKER_NAMES:
        raise ValueError(f"unknown controller {name!r}; valid: {', '.join(POLICY_NAMES)}")
    from controllers.hierarchical import HierarchicalPolicy

    return HierarchicalPolicy(name, **options)
