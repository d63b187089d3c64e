"""The plant's numba kernels give the bits of their Python source.

:mod:`rmpc_env.plant` integrates with ``@njit`` functions (no ``fastmath``). Each compiled
function is compared with its own Python source (``.py_func``) and with the public
pure-Python functions it replaces, bit for bit; and a whole plant run, compiled, is compared
with the same run in a process where numba is off (``NUMBA_DISABLE_JIT=1``: every kernel is
its Python source).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rmpc_env import plant as plant_module
from rmpc_env.model import VehicleParams
from rmpc_env.plant import SingleTrackPlant, fiala_tyre_force, servo_angle

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    not hasattr(plant_module._integrate, "py_func"), reason="numba is off (NUMBA_DISABLE_JIT=1): nothing compiled to compare"
)


def _random_states(n: int, seed: int) -> np.ndarray:
    """``(psi, vy, r, delta)`` rows: straight driving to hard sliding (both tyres beyond ``3 mu Fz / C``)."""
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(-0.6, 0.6, n), rng.uniform(-4.0, 4.0, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-0.3, 0.3, n)]
    )


@pytest.mark.parametrize("fiala", [True, False])
def test_compiled_derivative_equals_its_python_source(fiala):
    compiled = plant_module._single_track_derivative
    constants = SingleTrackPlant(VehicleParams(), road_mu=0.3)._constants()
    for psi, vy, r, delta in _random_states(2000, seed=1):
        args = (float(psi), float(vy), float(r), float(delta), *constants, fiala)
        assert compiled(*args) == compiled.py_func(*args)


def test_compiled_fiala_axle_force_is_twice_the_tyre_force():
    compiled = plant_module._fiala_axle_force
    rng = np.random.default_rng(2)
    C, mu_fz = 80_000.0, 0.5 * 3000.0
    alphas = np.concatenate([rng.uniform(-0.2, 0.2, 2000), [0.0, 0.5, -0.5]])
    sliding = 0
    for alpha in alphas:
        args = (C * math.tan(float(alpha)), 3.0 * mu_fz, 2.0 * mu_fz, 27.0 * mu_fz * mu_fz)
        force = compiled(*args)
        assert force == compiled.py_func(*args) == 2.0 * fiala_tyre_force(float(alpha), C, mu_fz)
        sliding += abs(force) == 2.0 * mu_fz
    assert 100 < sliding < len(alphas) - 100  # both branches ran


def test_compiled_servo_angle_equals_its_source():
    compiled = servo_angle
    rng = np.random.default_rng(3)
    for _ in range(3000):
        delta0, target = (float(v) for v in rng.uniform(-0.3, 0.3, 2))
        tau = float(rng.choice([0.0, 0.01, 0.03, 0.2]))
        t = float(rng.uniform(0.0, 0.1))
        args = (delta0, target, tau, 0.6, t)
        assert compiled(*args) == compiled.py_func(*args)


@pytest.mark.parametrize("ax", [0.0, -3.0])
@pytest.mark.parametrize("angle_mode", [False, True])
@pytest.mark.parametrize("fiala", [True, False])
def test_compiled_integration_equals_its_python_source(angle_mode, fiala, ax):
    compiled = plant_module._integrate
    constants = SingleTrackPlant(VehicleParams(), road_mu=0.5)._constants()
    rng = np.random.default_rng(4)
    flags = set()
    for psi, vy, r, delta in _random_states(300, seed=5):
        command = float(rng.uniform(-0.8, 0.8))  # beyond the limits at times: rate 0.6 rad/s, angle 0.3 rad
        args = (1.0, 4.0, float(psi), float(vy), float(r), float(delta), command, 0.05, 10, angle_mode, 0.6, 0.3, 0.03)
        out = compiled(*args, *constants, fiala, ax)
        assert out == compiled.py_func(*args, *constants, fiala, ax)
        if ax == 0.0:
            assert out[6] == constants[0]  # vx's bits unchanged
        else:
            assert out[6] == pytest.approx(constants[0] + ax * 0.05, rel=1e-12)
        flags.add(out[7:])
    assert len(flags) >= 3  # saturated and unsaturated steps


def plant_runs() -> list[list[str]]:
    """States (float hex) of plant runs through both tyres, both command modes, sliding,
    the actuator limits and a time-varying stiffness: the compiled and the Python path must agree."""
    runs = []
    for tyre, mode, ax in itertools.product(("fiala", "linear"), ("steering_rate", "steering_angle"), (0.0, -2.0)):
        plant = SingleTrackPlant(VehicleParams(), speed_mps=20.0, road_mu=0.3, tyre=tyre)
        plant.reset(np.array([0.0, 4.0, 0.0, 0.0, 0.0, 0.0]))
        plant.set_longitudinal_acceleration(ax)  # braking from 20 to 8 m/s over the run
        states = []
        for k in range(120):
            plant.set_stiffness(80_000.0 * (1.0 + 0.2 * math.sin(0.1 * k)), 80_000.0 * (1.0 - 0.2 * math.sin(0.07 * k)))
            command = 0.9 * math.sin(0.15 * k) if mode == "steering_rate" else 0.4 * math.copysign(1.0, math.sin(0.2 * k))
            out = plant.step(command, 0.05, mode)
            values = [*plant.state_tuple, plant.speed_mps, out["steering_rate_applied"], plant.lateral_acceleration()]
            flags = f"{out['servo_rate_saturated']:d}{out['servo_angle_saturated']:d}"
            states.append(" ".join(float(v).hex() for v in values) + " " + flags)
        runs.append(states)
    return runs


def test_compiled_plant_equals_the_pure_python_plant():
    code = (
        "import json, types, test_plant_compiled as t; from rmpc_env import plant; "
        "assert isinstance(plant._integrate, types.FunctionType); print(json.dumps(t.plant_runs()))"
    )
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)])}
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    python_runs = json.loads(result.stdout)
    assert hasattr(plant_module._integrate, "py_func")  # compiled here
    compiled_runs = plant_runs()
    assert compiled_runs == python_runs
    flags = {line[-2:] for run in compiled_runs for line in run}
    assert {"00", "10"} <= flags  # unsaturated and rate-saturated steps
    assert any(flag[1] == "1" for flag in flags)  # the angle limit
