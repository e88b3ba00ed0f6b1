"""Batched rotations: Hamilton quaternions (scalar first) and SO(3) exp/log, in torch."""

from pdr.geometry.quaternion import (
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
