"""Cost weights shared by every MPC, so decoupled and coupled controllers optimise the same cost.

Per actuated joint and prediction step k (paper eq. 8):
    Q·(q_goal − q[k])² + R·q̇[k]² + S·((P0[k] − P_T)² + (P1[k] − P_T)²)
plus slack_weight·s² (+ slack_l1·s) for the softened joint limits, and du_weight·(ΔPd)² on command
changes (0 in the paper; a small value regularises). Passive joints get R·q̇² only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ParameterError


@dataclass(frozen=True)
class MpcWeights:
    """q_weight Q [1/rad²], v_weight R [s²/rad²], p_weight S [1/kPa²], p_target_kpa P_T [kPa],
    du_weight [1/kPa²], slack_weight [1/rad²] and slack_l1 [1/rad] for joint-limit slacks."""

    q_weight: float = 100.0
    v_weight: float = 1.0
    # S = 1e-5 (was 1e-3): over the paper's 67 ms horizon the angle barely responds to a pressure
    # change, so S·(P − P_T)² dominates and pulls pressures off the holding value; on the grub
    # (four-state MPC, 30°/60° goals) S = 1e-3 left 3.5°/7.3° steady-state error, 1e-4 0.4°/0.9°,
    # 1e-5 0.04°/0.09°.
    p_weight: float = 1e-5
    p_target_kpa: float = 50.0
    du_weight: float = 1e-4
    slack_weight: float = 1e5
    slack_l1: float = 1e3

    def __post_init__(self) -> None:
        for name in ("q_weight", "v_weight", "p_weight", "p_target_kpa", "du_weight", "slack_weight", "slack_l1"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(name, v, "a finite number >= 0", "MpcWeights")
            object.__setattr__(self, name, float(v))
        if self.q_weight == 0:
            raise ParameterError("q_weight", self.q_weight, "> 0 (otherwise the goal is ignored)", "MpcWeights")
