"""The compiled rectangle distance is shapely's (GEOS's) number, bit for bit, or hands over to shapely."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from rmpc_env import geometry
from rmpc_env.geometry import SEPARATION_MARGIN_M, rectangle_distance


def shapely_distance(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """shapely's distance between the rectangles ``(x, y, heading, length, width)``, with the
    corners of :func:`rmpc_env.traffic.footprint` (the rings clearance built before)."""

    def ring(x, y, heading, length, width):
        c, s = math.cos(heading), math.sin(heading)
        hl, hw = 0.5 * length, 0.5 * width
        return [(x + c * lx - s * ly, y + s * lx + c * ly) for lx, ly in ((-hl, -hw), (-hl, hw), (hl, hw), (hl, -hw))]

    shapes = shapely.polygons(np.array([ring(*a), ring(*b)], dtype=float))
    return float(shapely.distance(shapes[0], shapes[1]))


def random_pairs(n: int, seed: int):
    """Pairs like the road's: the ego near lane centres, vehicles, pedestrians, obstacles at
    random and axis-parallel headings, from far apart down to overlapping."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        x, y = rng.uniform(-300.0, 2000.0), rng.choice([0.0, 4.0, 8.0]) + rng.normal(0.0, 0.5)
        heading = 0.0 if k % 4 == 3 else rng.normal(0.0, 0.1)
        x2 = x + rng.uniform(-15.0, 15.0)
        y2 = y + rng.choice([-4.0, 0.0, 4.0, rng.uniform(-5.0, 5.0)])
        heading2 = rng.choice([0.0, rng.normal(0.0, 0.05), math.pi / 2, -math.pi / 2]) if k % 4 else rng.uniform(-3.0, 3.0)
        length2, width2 = [(5.0, 2.0), (4.5, 2.0), (0.6, 0.6), (rng.uniform(1.0, 10.0), rng.uniform(0.5, 3.0))][k % 4]
        yield (float(x), float(y), float(heading), 4.7, 1.9), (float(x2), float(y2), float(heading2), length2, width2)


def test_rectangle_distance_is_shapelys_bit_for_bit():
    answered = handed_over = 0
    for a, b in random_pairs(6000, seed=0):
        distance = rectangle_distance(*a, *b)
        if distance < 0.0:
            handed_over += 1
            assert distance == -1.0
            assert shapely_distance(a, b) < 1e-5  # only overlapping or (nearly) touching shapes
            continue
        answered += 1
        assert distance == shapely_distance(a, b), (a, b)
    assert answered > 5000 and handed_over > 100


@pytest.mark.parametrize("gap", [1e-5, 1e-3, 0.1, 0.37, 2.0])
@pytest.mark.parametrize("heading2", [0.0, 1e-9, -1e-4, math.pi, math.pi / 2])
def test_parallel_and_nearly_parallel_edges_at_small_gaps(gap, heading2):
    # side by side, rear to front and in between: many edge pairs at (nearly) the same distance
    for dx in (0.0, 4.7 / 2 + 2.25 + gap, 1.3, -3.1):
        for dy in (1.9 / 2 + 1.0 + gap, 0.0 if dx else 1.9 / 2 + 1.0 + gap):
            a = (123.456, 4.0, 0.0, 4.7, 1.9)
            b = (123.456 + dx, 4.0 + dy, heading2, 4.5, 2.0)
            distance = rectangle_distance(*a, *b)
            if distance >= 0.0:
                assert distance == shapely_distance(a, b), (a, b)


def test_overlap_and_touching_are_handed_to_shapely():
    a = (0.0, 4.0, 0.0, 4.7, 1.9)
    assert rectangle_distance(*a, 1.0, 4.5, 0.3, 4.5, 2.0) == -1.0  # overlapping
    assert rectangle_distance(*a, 0.0, 4.0, 0.0, 0.6, 0.6) == -1.0  # inside
    assert rectangle_distance(*a, 4.7 / 2 + 2.25, 4.0, 0.0, 4.5, 2.0) == -1.0  # touching
    gap = 2 * SEPARATION_MARGIN_M
    b = (4.7 / 2 + 2.25 + gap, 4.0, 0.0, 4.5, 2.0)
    assert rectangle_distance(*a, *b) == shapely_distance(a, b) == pytest.approx(gap, abs=1e-9)


@pytest.mark.skipif(not hasattr(rectangle_distance, "py_func"), reason="numba is off (NUMBA_DISABLE_JIT=1)")
def test_compiled_geometry_equals_its_python_source():
    for a, b in random_pairs(400, seed=1):
        assert rectangle_distance(*a, *b) == rectangle_distance.py_func(*a, *b)
        args = (*a[:2], *b[:2], a[0] + 1.0, b[1] - 2.0, b[0], a[1])
        assert geometry._segment_to_segment(*args) == geometry._segment_to_segment.py_func(*args)
