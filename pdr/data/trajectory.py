"""An estimated trajectory, as a smoother or filter writes it (``trajectory.csv`` in the format).

Shapes: T samples, K sensors. Frames: position/velocity in the estimator's L frame (z up),
``q_lb`` body→L scalar first, biases in each sensor frame S_i.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Trajectory:
    """An estimated trajectory of one walk.

    Attributes:
        t: ``(T,)`` s.
        p_l: ``(T, 3)`` m, position of the body origin in L.
        q_lb: ``(T, 4)`` orientation q^LB, scalar first.
        v_l: ``(T, 3)`` m/s, velocity in L.
        b_g: ``(T, K, 3)`` rad/s estimated gyro biases in S_i, or None.
        b_a: ``(T, K, 3)`` m/s² estimated accelerometer biases in S_i, or None.
        stance: ``(T,)`` bool, the stance mask that was used, or None.
        std: marginal standard deviations by column name of the format (``std_px``,
            ``std_yaw``, ``std_bg0_x``, …), each ``(T,)``.
    """

    t: np.ndarray
    p_l: np.ndarray
    q_lb: np.ndarray
    v_l: np.ndarray
    b_g: np.ndarray | None = None
    b_a: np.ndarray | None = None
    stance: np.ndarray | None = None
    std: dict[str, np.ndarray] = field(default_factory=dict)


def concatenate(parts: list[Trajectory]) -> Trajectory:
    """Consecutive pieces of one walk's trajectory as one, rows in order.

    The ``std`` columns that every piece has; ``b_g``, ``b_a``, ``stance`` where the first piece
    has them.
    """

    def cat(name: str) -> np.ndarray | None:
        first = getattr(parts[0], name)
        return None if first is None else np.concatenate([getattr(p, name) for p in parts])

    keys = [k for k in parts[0].std if all(k in p.std for p in parts)]
    return Trajectory(
        t=cat("t"), p_l=cat("p_l"), q_lb=cat("q_lb"), v_l=cat("v_l"), b_g=cat("b_g"),
        b_a=cat("b_a"), stance=cat("stance"),
        std={k: np.concatenate([p.std[k] for p in parts]) for k in keys},
    )  # fmt: skip
