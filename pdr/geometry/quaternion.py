"""Unit quaternions, Hamilton convention, scalar first: ``q = (w, x, y, z)``.

``q_lb`` rotates body-frame vectors into the local level frame L: ``v_l = q_lb ⊗ v_b ⊗ q_lb*``.
All functions broadcast over leading dimensions and are differentiable (autograd, ``torch.func``)
everywhere, including at zero rotation: the small-angle branches use Taylor series.
"""

from __future__ import annotations

import torch

Tensor = torch.Tensor

# Below this angle (rad) exp/log use their Taylor series; chosen so that the series' first dropped
# term is below float64 round-off while 1/θ stays well conditioned above it.
_SMALL_ANGLE = 1e-4


def quat_identity(*shape: int, dtype=torch.float64, device=None) -> Tensor:
    """Identity quaternions of shape ``(*shape, 4)``."""
    q = torch.zeros(*shape, 4, dtype=dtype, device=device)
    q[..., 0] = 1.0
    return q


def quat_mul(p: Tensor, q: Tensor) -> Tensor:
    """Hamilton product ``p ⊗ q``, shapes ``(..., 4)``."""
    pw, px, py, pz = p.unbind(-1)
    qw, qx, qy, qz = q.unbind(-1)
    return torch.stack(
        (
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ),
        dim=-1,
    )


def quat_conj(q: Tensor) -> Tensor:
    """Conjugate (the inverse of a unit quaternion)."""
    return torch.cat((q[..., :1], -q[..., 1:]), dim=-1)


def quat_normalize(q: Tensor) -> Tensor:
    """Scale to unit norm, with the sign chosen so that ``w >= 0``."""
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``: ``R(q) @ v``."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


def quat_rotate_inverse(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors by the inverse of ``q``: ``R(q)ᵀ @ v``."""
    return quat_rotate(quat_conj(q), v)


def quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrix ``R(q)`` of shape ``(..., 3, 3)`` for unit ``q``."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        (
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


def matrix_to_quat(r: Tensor) -> Tensor:
    """Unit quaternion (``w >= 0``) of rotation matrices ``(..., 3, 3)`` (Shepperd's method)."""
    m = r
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = torch.stack(
        (
            torch.stack((1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                         m[..., 1, 0] - m[..., 0, 1]), -1),
            torch.stack((m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - trace,
                         m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]), -1),
            torch.stack((m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                         1 + 2 * m[..., 1, 1] - trace, m[..., 1, 2] + m[..., 2, 1]), -1),
            torch.stack((m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                         m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - trace), -1),
        ),
        dim=-2,
    )  # fmt: skip
    diag = torch.stack((trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]), -1)
    best = diag.argmax(-1, keepdim=True)
    q = torch.take_along_dim(cands, best[..., None], dim=-2).squeeze(-2)
    return quat_normalize(q)


def so3_exp(phi: Tensor) -> Tensor:
    """Quaternion of the rotation vector ``phi (..., 3)`` (rad): ``exp(phi / 2)``.

    Rotating by the result is a rotation by ``|phi|`` about ``phi / |phi|``.
    """
    theta2 = (phi * phi).sum(-1, keepdim=True)
    small = theta2 < _SMALL_ANGLE**2
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    half = 0.5 * theta
    # sin(θ/2)/θ and cos(θ/2), with Taylor series near zero (exact to O(θ⁴)).
    k = torch.where(small, 0.5 - theta2 / 48.0, torch.sin(half) / theta)
    w = torch.where(small, 1.0 - theta2 / 8.0, torch.cos(half))
    return torch.cat((w, k * phi), dim=-1)


def so3_log(q: Tensor) -> Tensor:
    """Rotation vector (rad, ``(..., 3)``, angle in [0, π]) of unit quaternions ``q``."""
    q = torch.where(q[..., :1] < 0, -q, q)
    w = q[..., :1].clamp(max=1.0)
    u = q[..., 1:]
    s2 = (u * u).sum(-1, keepdim=True)
    small = s2 < _SMALL_ANGLE**2
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    # θ/sin(θ/2) = 2·atan2(s, w)/s, series 2/w·(1 + s²/(3w²)) near s = 0 (w ≈ 1 there).
    k = torch.where(small, 2.0 / w * (1.0 + s2 / (3.0 * w * w)), 2.0 * torch.atan2(s, w) / s)
    return k * u


def skew(v: Tensor) -> Tensor:
    """Cross-product matrix ``[v]×`` of shape ``(..., 3, 3)``: ``skew(a) @ b == a × b``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack((o, -z, y, z, o, -x, -y, x, o), -1).reshape(*v.shape[:-1], 3, 3)


def quat_yaw(q: Tensor) -> Tensor:
    """Heading angle (rad) about L's z axis of ``q_lb``, in (-π, π] (z-y-x Euler yaw)."""
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
