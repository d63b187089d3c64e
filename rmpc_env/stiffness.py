"""Cornering-stiffness schedule of the plant: the true ``(Cf, Cr)`` over an episode.

Each tyre's stiffness is its nominal value times ``exp(l(t))`` with a log-factor ``l``:

============== ==================================================================
mode           log-factor of each tyre (front, rear)
============== ==================================================================
``fixed``      ``log(stiffness_factors[i])``, constant (no random draw)
``episode``    ``u_i * log(kappa)``, ``u_i`` uniform in [-1, 1], drawn at the reset
``time_varying`` ``log(kappa) * sin(2 pi f_i t + phi_i)``, ``f_i`` uniform in
               ``variation_hz``, ``phi_i`` uniform in [0, 2 pi), drawn at the reset
============== ==================================================================

so the stiffness stays inside ``[C/kappa, kappa*C]`` in every mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rmpc_env.model import VehicleParams
from rmpc_env.spec import STIFFNESS_MODES

__all__ = ["StiffnessSchedule"]


@dataclass(frozen=True)
class StiffnessSchedule:
    """True cornering stiffness ``(Cf, Cr)`` (N/rad per tyre) as a function of the env time.

    Build it with :meth:`sample`; evaluate it with :meth:`at`.

    :param nominal: vehicle parameters whose ``Cf``, ``Cr`` are the nominal stiffnesses
    :param mode: one of :data:`rmpc_env.spec.STIFFNESS_MODES`
    :param kappa: half-width of the stiffness box ``[C/kappa, kappa*C]``, >= 1
    :param log_factors: ``(l_f, l_r)`` of the ``fixed`` and ``episode`` modes
    :param frequencies_hz: ``(f_f, f_r)`` of the ``time_varying`` mode (Hz)
    :param phases_rad: ``(phi_f, phi_r)`` of the ``time_varying`` mode (rad)
    """

    nominal: VehicleParams
    mode: str
    kappa: float
    log_factors: tuple[float, float] = (0.0, 0.0)
    frequencies_hz: tuple[float, float] = (0.0, 0.0)
    phases_rad: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def sample(
        cls,
        mode: str,
        kappa: float,
        np_random: np.random.Generator,
        factors: tuple[float, float] = (1.0, 1.0),
        variation_hz: tuple[float, float] = (0.05, 0.3),
        nominal: VehicleParams | None = None,
    ) -> StiffnessSchedule:
        """Draw a schedule (two uniform draws per tyre-set from ``np_random``, none in ``fixed``).

        :param mode: one of :data:`rmpc_env.spec.STIFFNESS_MODES`
        :param kappa: stiffness box ``[C/kappa, kappa*C]``, >= 1
        :param np_random: the env's seeded generator
        :param factors: ``(Cf/C, Cr/C)`` of the ``fixed`` mode
        :param variation_hz: ``(low, high)`` frequency range of the ``time_varying`` mode (Hz)
        :param nominal: nominal parameters (default :class:`VehicleParams`)
        """
        if mode not in STIFFNESS_MODES:
            raise ValueError(f"stiffness mode must be one of {STIFFNESS_MODES}, got {mode!r}")
        nominal = VehicleParams() if nominal is None else nominal
        if mode == "fixed":
            return cls(nominal, mode, kappa, log_factors=(math.log(factors[0]), math.log(factors[1])))
        if mode == "episode":
            u = np_random.uniform(-1.0, 1.0, size=2)
            return cls(nominal, mode, kappa, log_factors=(float(u[0]) * math.log(kappa), float(u[1]) * math.log(kappa)))
        lo, hi = variation_hz
        f = np_random.uniform(lo, hi, size=2)
        p = np_random.uniform(0.0, 2.0 * math.pi, size=2)
        return cls(nominal, mode, kappa, frequencies_hz=(float(f[0]), float(f[1])), phases_rad=(float(p[0]), float(p[1])))

    @property
    def time_varying(self) -> bool:
        """Whether the stiffness changes within the episode (the plant must be updated every frame)."""
        return self.mode == "time_varying"

    def at(self, t: float) -> tuple[float, float]:
        """True ``(Cf, Cr)`` (N/rad per tyre) at env time ``t`` (s)."""
        p = self.nominal
        if self.mode != "time_varying":
            return p.Cf * math.exp(self.log_factors[0]), p.Cr * math.exp(self.log_factors[1])
        log_k = math.log(self.kappa)
        (ff, fr), (pf, pr) = self.frequencies_hz, self.phases_rad
        return (
            p.Cf * math.exp(log_k * math.sin(2.0 * math.pi * ff * t + pf)),
            p.Cr * math.exp(log_k * math.sin(2.0 * math.pi * fr * t + pr)),
        )
