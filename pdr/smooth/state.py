"""The smoother's state at every sample, its tangent layout and the manifold update ⊕.

Per node (sample) t of each walk: p_l, v_l, a_l (m, m/s, m/s² in L), q_lb (unit quaternion,
body→L), omega_b, alpha_b (rad/s, rad/s² of B w.r.t. L, in B) and, per sensor i of the array,
b_g[i] (rad/s) and b_a[i] (m/s²) in S_i (eqs 1–2 of the paper).

Tangent vector of one node, dimension ``n = 18 + 6K``::

    [δp (3), δv (3), δa (3), δθ (3), δω (3), δα (3), δb_g[0..K-1] (3K), δb_a[0..K-1] (3K)]

⊕ law (retract) and its inverse ⊖ (local)::

    q ⊕ δθ = normalize(q ⊗ so3_exp(δθ))        (right, body-frame perturbation)
    x ⊕ δx = x + δx                             (every other variable)
    y ⊖ x  = (so3_log(q_x* ⊗ q_y), y - x, ...)  so that (x ⊕ δ) ⊖ x = δ for |δθ| < π
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pdr.geometry.quaternion import quat_conj, quat_mul, quat_normalize, so3_exp, so3_log

Tensor = torch.Tensor

#: Variables common to the array, in tangent order, each 3 tangent dimensions.
BODY_VARIABLES = ("p_l", "v_l", "a_l", "q_lb", "omega_b", "alpha_b")
#: Variables with one value per sensor, ``(..., K, 3)``.
SENSOR_VARIABLES = ("b_g", "b_a")


def tangent_dim(n_sensors: int) -> int:
    """Tangent dimension ``n = 18 + 6K`` of one node."""
    return 3 * len(BODY_VARIABLES) + 6 * n_sensors


def tangent_index(name: str, n_sensors: int, sensor: int = 0) -> int:
    """First tangent index of variable ``name`` (of sensor ``sensor`` for b_g, b_a)."""
    if name in BODY_VARIABLES:
        return 3 * BODY_VARIABLES.index(name)
    base = 3 * len(BODY_VARIABLES) + 3 * n_sensors * SENSOR_VARIABLES.index(name)
    return base + 3 * sensor


def perturb(name: str, value: Tensor, delta: Tensor) -> Tensor:
    """``value ⊕ delta`` for one variable, without renormalization (used inside autograd)."""
    if name == "q_lb":
        return quat_mul(value, so3_exp(delta))
    return value + delta


@dataclass
class SmootherState:
    """The state of B walks at N nodes (padded walks carry arbitrary finite values).

    Attributes:
        p_l: ``(B, N, 3)`` m; v_l ``(B, N, 3)`` m/s; a_l ``(B, N, 3)`` m/s², in L.
        q_lb: ``(B, N, 4)`` unit quaternions, scalar first.
        omega_b: ``(B, N, 3)`` rad/s; alpha_b ``(B, N, 3)`` rad/s², in B.
        b_g: ``(B, N, K, 3)`` rad/s; b_a ``(B, N, K, 3)`` m/s², in S_i.
    """

    p_l: Tensor
    v_l: Tensor
    a_l: Tensor
    q_lb: Tensor
    omega_b: Tensor
    alpha_b: Tensor
    b_g: Tensor
    b_a: Tensor

    @property
    def n_sensors(self) -> int:
        """Number of sensors K."""
        return int(self.b_g.shape[-2])

    @property
    def dim(self) -> int:
        """Tangent dimension n of a node."""
        return tangent_dim(self.n_sensors)

    def variable(self, name: str) -> Tensor:
        """The tensor of variable ``name``."""
        return getattr(self, name)

    def _split(self, delta: Tensor) -> dict[str, Tensor]:
        b, n = delta.shape[:2]
        k = self.n_sensors
        out = {name: delta[..., 3 * j : 3 * j + 3] for j, name in enumerate(BODY_VARIABLES)}
        for j, name in enumerate(SENSOR_VARIABLES):
            start = 18 + 3 * k * j
            out[name] = delta[..., start : start + 3 * k].reshape(b, n, k, 3)
        return out

    def retract(self, delta: Tensor) -> SmootherState:
        """``self ⊕ delta`` for ``delta: (B, N, n)``."""
        d = self._split(delta)
        q = quat_normalize(quat_mul(self.q_lb, so3_exp(d["q_lb"])))
        fields = {name: self.variable(name) + d[name] for name in d if name != "q_lb"}
        return SmootherState(q_lb=q, **fields)

    def local(self, other: SmootherState) -> Tensor:
        """``other ⊖ self``, ``(B, N, n)``: the delta with ``self.retract(delta) == other``."""
        parts = []
        for name in BODY_VARIABLES:
            if name == "q_lb":
                parts.append(so3_log(quat_mul(quat_conj(self.q_lb), other.q_lb)))
            else:
                parts.append(other.variable(name) - self.variable(name))
        for name in SENSOR_VARIABLES:
            parts.append((other.variable(name) - self.variable(name)).flatten(-2))
        return torch.cat(parts, dim=-1)

    def select(self, keep: Tensor, other: SmootherState) -> SmootherState:
        """Per walk: ``self`` where ``keep (B,)`` is True, else ``other``."""

        def pick(a: Tensor, b: Tensor) -> Tensor:
            return torch.where(keep.reshape(-1, *([1] * (a.dim() - 1))), a, b)

        names = BODY_VARIABLES + SENSOR_VARIABLES
        return SmootherState(**{n: pick(self.variable(n), other.variable(n)) for n in names})

    def additive_norm(self) -> Tensor:
        """``(B,)`` Euclidean norm of every variable but the orientation (for ``xtol``)."""
        total = 0.0
        for name in BODY_VARIABLES + SENSOR_VARIABLES:
            if name != "q_lb":
                total = total + self.variable(name).square().flatten(1).sum(-1)
        return torch.sqrt(total)
