"""Distance between two rotated rectangles, compiled: GEOS's polygon distance without shapely's per-call cost.

:func:`rmpc_env.traffic.clearance` measures the distance between the ego's rectangle and
the nearby road users' (highway-env's collision shapes) at every traffic frame. shapely
(GEOS ``DistanceOp``) computes it exactly; building the shapely polygons costs more than
the distance itself. :func:`rectangle_distance` computes the same number, bit for bit, for
rectangles that are apart: GEOS then finds no vertex of one inside the other, and its
result is the smallest segment-to-segment distance over the edge pairs of the two closed
rings, with its envelope pruning in its order and its formulas (the comp.graphics.algorithms
point-to-segment distance; ``std::min`` / ``std::max`` are the comparisons below). For
rectangles that overlap or nearly touch (GEOS's robust point-in-polygon test decides there)
it returns ``-1`` and the caller asks shapely. Tested bit for bit against shapely.
"""

from __future__ import annotations

import math

from rmpc_env._jit import compiled

__all__ = ["SEPARATION_MARGIN_M", "rectangle_corners", "rectangle_distance"]

SEPARATION_MARGIN_M = 1e-6
"""Gap (m) by which :func:`rectangle_distance` (and :func:`rmpc_env.traffic.clearly_separated`,
the collision test's skip) wants the rectangles apart on a separating axis before it answers
itself: far above the round-off of the projections (~1e-11 m for coordinates up to 1e5 m), so
that no vertex of one is inside the other."""


@compiled
def _point_distance(px: float, py: float, qx: float, qy: float) -> float:
    dx = px - qx
    dy = py - qy
    return math.sqrt(dx * dx + dy * dy)


@compiled
def _point_to_segment(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance from ``p`` to the segment ``ab`` (GEOS ``Distance::pointToSegment``)."""
    if ax == bx and ay == by:
        return _point_distance(px, py, ax, ay)
    len2 = (bx - ax) * (bx - ax) + (by - ay) * (by - ay)
    r = ((px - ax) * (bx - ax) + (py - ay) * (by - ay)) / len2
    if r <= 0.0:
        return _point_distance(px, py, ax, ay)
    if r >= 1.0:
        return _point_distance(px, py, bx, by)
    s = ((ay - py) * (bx - ax) - (ax - px) * (by - ay)) / len2
    return abs(s) * math.sqrt(len2)


@compiled
def _segment_to_segment(
    ax: float, ay: float, bx: float, by: float, cx: float, cy: float, dx: float, dy: float
) -> float:  # fmt: skip
    """Distance between the segments ``ab`` and ``cd`` (GEOS ``Distance::segmentToSegment``)."""
    if ax == bx and ay == by:
        return _point_to_segment(ax, ay, cx, cy, dx, dy)
    if cx == dx and cy == dy:
        return _point_to_segment(dx, dy, ax, ay, bx, by)
    no_intersection = False
    if min(cx, dx) > max(ax, bx) or max(cx, dx) < min(ax, bx) or min(cy, dy) > max(ay, by) or max(cy, dy) < min(ay, by):
        no_intersection = True  # the envelopes are apart
    else:
        denom = (bx - ax) * (dy - cy) - (by - ay) * (dx - cx)
        if denom == 0.0:
            no_intersection = True
        else:
            r_num = (ay - cy) * (dx - cx) - (ax - cx) * (dy - cy)
            s_num = (ay - cy) * (bx - ax) - (ax - cx) * (by - ay)
            s = s_num / denom
            r = r_num / denom
            if r < 0.0 or r > 1.0 or s < 0.0 or s > 1.0:
                no_intersection = True
    if no_intersection:
        return min(
            _point_to_segment(ax, ay, cx, cy, dx, dy),
            _point_to_segment(bx, by, cx, cy, dx, dy),
            _point_to_segment(cx, cy, ax, ay, bx, by),
            _point_to_segment(dx, dy, ax, ay, bx, by),
        )
    return 0.0


@compiled
def _envelope_distance_squared(
    minx: float, maxx: float, miny: float, maxy: float, minx2: float, maxx2: float, miny2: float, maxy2: float
) -> float:  # fmt: skip
    """Squared distance between two envelopes (GEOS ``Envelope::distanceSquared``)."""
    ex = max(maxx, maxx2) - min(minx, minx2) - (maxx - minx) - (maxx2 - minx2)
    ey = max(maxy, maxy2) - min(miny, miny2) - (maxy - miny) - (maxy2 - miny2)
    ex = ex if ex > 0.0 else 0.0
    ey = ey if ey > 0.0 else 0.0
    return ex * ex + ey * ey


@compiled
def rectangle_corners(
    x: float, y: float, heading: float, length: float, width: float
) -> tuple[tuple[float, float, float, float, float], tuple[float, float, float, float, float]]:  # fmt: skip
    """``x`` and ``y`` of the closed ring of :func:`rmpc_env.traffic.footprint` (its 4 corners, then the first again)."""
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = 0.5 * length, 0.5 * width
    x0, y0 = x + c * -hl - s * -hw, y + s * -hl + c * -hw
    x1, y1 = x + c * -hl - s * hw, y + s * -hl + c * hw
    x2, y2 = x + c * hl - s * hw, y + s * hl + c * hw
    x3, y3 = x + c * hl - s * -hw, y + s * hl + c * -hw
    return (x0, x1, x2, x3, x0), (y0, y1, y2, y3, y0)


@compiled
def _separated(xs: tuple, ys: tuple, xs2: tuple, ys2: tuple, heading: float, heading2: float) -> bool:
    """Whether an edge normal of one of the rectangles separates them by more than :data:`SEPARATION_MARGIN_M`."""
    for h in (heading, heading2):
        c, s = math.cos(h), math.sin(h)
        for nx, ny in ((c, s), (-s, c)):
            min_a = max_a = xs[0] * nx + ys[0] * ny
            min_b = max_b = xs2[0] * nx + ys2[0] * ny
            for k in range(1, 4):
                pa = xs[k] * nx + ys[k] * ny
                pb = xs2[k] * nx + ys2[k] * ny
                min_a, max_a = min(min_a, pa), max(max_a, pa)
                min_b, max_b = min(min_b, pb), max(max_b, pb)
            if min_b - max_a > SEPARATION_MARGIN_M or min_a - max_b > SEPARATION_MARGIN_M:
                return True
    return False


@compiled
def rectangle_distance(
    x: float, y: float, heading: float, length: float, width: float,
    x2: float, y2: float, heading2: float, length2: float, width2: float,
) -> float:  # fmt: skip
    """shapely's ``distance`` between the rectangles of :func:`rmpc_env.traffic.footprint` (m), or ``-1``.

    :param x: centre ``x`` of the first rectangle (m); ``y``, ``heading`` (rad), ``length``,
        ``width`` (m) likewise; the second rectangle's with the suffix 2
    :return: the distance, bit for bit shapely's ``distance(polygon(ring), polygon(ring2))``
        for rectangles separated by more than :data:`SEPARATION_MARGIN_M`; ``-1.0`` otherwise
        (overlapping or nearly touching: ask shapely)
    """
    xs, ys = rectangle_corners(x, y, heading, length, width)
    xs2, ys2 = rectangle_corners(x2, y2, heading2, length2, width2)
    if not _separated(xs, ys, xs2, ys2, heading, heading2):
        return -1.0
    # GEOS DistanceOp::computeMinDistance(line0, line1): the envelope of the second ring,
    # then every segment pair not pruned by its envelope distance, first ring outer
    env2 = (min(xs2[:4]), max(xs2[:4]), min(ys2[:4]), max(ys2[:4]))
    best = math.inf
    for i in range(4):
        ax, ay, bx, by = xs[i], ys[i], xs[i + 1], ys[i + 1]
        seg = (min(ax, bx), max(ax, bx), min(ay, by), max(ay, by))
        if _envelope_distance_squared(seg[0], seg[1], seg[2], seg[3], env2[0], env2[1], env2[2], env2[3]) > best * best:
            continue
        for j in range(4):
            cx, cy, dx, dy = xs2[j], ys2[j], xs2[j + 1], ys2[j + 1]
            if (
                _envelope_distance_squared(seg[0], seg[1], seg[2], seg[3], min(cx, dx), max(cx, dx), min(cy, dy), max(cy, dy))
                > best * best
            ):
                continue
            distance = _segment_to_segment(ax, ay, bx, by, cx, cy, dx, dy)
            if distance < best:
                best = distance
            if best <= 0.0:
                return best
    return best
