"""Batched rotations: Hamilton quaternions (scalar first) and SO(3) exp/log, in torch.

torch is the ``smooth`` extra: without it, importing this package raises
:class:`pdr.extras.MissingExtraError` naming the extra.
"""

from pdr.extras import require

require("torch", "pdr.geometry")

from pdr.geometry.quaternion import (  # noqa: E402
    matrix_to_quat,
    quat_conj,
    quat_identity,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_rotate_inverse,
    quat_to_matrix,
    quat_yaw,
    skew,
    so3_exp,
    so3_log,
)

__all__ = [
    "matrix_to_quat",
    "quat_conj",
    "quat_identity",
    "quat_mul",
    "quat_normalize",
    "quat_rotate",
    "quat_rotate_inverse",
    "quat_to_matrix",
    "quat_yaw",
    "skew",
    "so3_exp",
    "so3_log",
]
