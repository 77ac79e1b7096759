"""Drift: the arm is not the same from one trial to the next, nor over a trial.

- DriftParams: every bladder gain γ_b and every joint's fabric stiffness are multiplied by
  1 + ε_trial + ε(t): ε_trial ~ N(0, trial_sigma²) drawn once per plant (a trial), ε(t) an
  Ornstein–Uhlenbeck process of stationary std drift_sigma and correlation time drift_tau_s, updated
  every update_s (exactly discretised: ε ← a·ε + σ·sqrt(1 − a²)·N(0, 1), a = exp(−update_s/τ)).
- LeakParams: a small orifice from each bladder to atmosphere (ISO 6358 flow, valve.py), so a bladder
  loses pressure with its valve closed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._checks import numbers


@dataclass(frozen=True)
class DriftParams:
    """trial_sigma, drift_sigma: relative stds [-]; drift_tau_s: correlation time [s]; update_s: how
    often the drift is advanced [s]."""

    trial_sigma: float = 0.03
    drift_sigma: float = 0.02
    drift_tau_s: float = 60.0
    update_s: float = 0.01

    def __post_init__(self) -> None:
        numbers(self, "DriftParams", {"trial_sigma": (0.0, 0.3), "drift_sigma": (0.0, 0.3),
                                      "drift_tau_s": (0.0, 1e6), "update_s": (0.0, 10.0)},
                lo_open=("drift_tau_s", "update_s"))


@dataclass(frozen=True)
class LeakParams:
    """conductance_m3_per_s_pa: sonic conductance of each bladder's leak to atmosphere [m³/(s·Pa)]."""

    conductance_m3_per_s_pa: float = 1e-12

    def __post_init__(self) -> None:
        numbers(self, "LeakParams", {"conductance_m3_per_s_pa": (0.0, 1e-8)})


class OrnsteinUhlenbeck:
    """A vector OU process, zero mean, stationary std sigma, correlation time tau_s [s], started from
    its stationary distribution and advanced by step() in increments of dt_s [s]."""

    def __init__(self, rng: np.random.Generator, size: int, sigma: float, tau_s: float, dt_s: float) -> None:
        self._rng, self.sigma = rng, float(sigma)
        self._a = math.exp(-dt_s / tau_s)
        self._b = self.sigma * math.sqrt(1.0 - self._a * self._a)
        self.value = rng.normal(0.0, self.sigma, size) if self.sigma > 0.0 else np.zeros(size)

    def step(self) -> np.ndarray:
        if self.sigma > 0.0:
            self.value = self._a * self.value + self._b * self._rng.normal(0.0, 1.0, self.value.size)
        return self.value


class OuBank:
    """OrnsteinUhlenbeck processes that share one generator, advanced together: value (Σ sizes,) holds
    their values end to end (the processes' own .value is the start and is not updated). step() gives
    the numbers stepping each process in turn would give, bit for bit (a·ε + b·z per entry, the
    normals in the same order), with the normals of `block` updates drawn in one call."""

    def __init__(self, processes: list[OrnsteinUhlenbeck], block: int = 100) -> None:
        self._rng = processes[0]._rng if processes else None
        self.value = np.concatenate([p.value for p in processes]) if processes else np.zeros(0)
        self._a = np.concatenate([np.full(p.value.size, p._a if p.sigma > 0.0 else 1.0) for p in processes])
        self._b = [(p._b, p.value.size, p.sigma > 0.0) for p in processes]
        self._n_live = sum(size for _, size, on in self._b if on)
        self._block, self._row, self._bz = int(block), int(block), None

    def _draw(self) -> None:
        z = self._rng.normal(0.0, 1.0, (self._block, self._n_live)) if self._n_live else None
        bz, col, zc = np.zeros((self._block, self.value.size)), 0, 0
        for b, size, on in self._b:
            if on:
                bz[:, col:col + size] = b * z[:, zc:zc + size]
                zc += size
            col += size
        self._bz, self._row = bz, 0

    def step(self) -> np.ndarray:
        if self._n_live:
            if self._row >= self._block:
                self._draw()
            self.value = self._a * self.value + self._bz[self._row]
            self._row += 1
        return self.value
