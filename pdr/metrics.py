"""Trajectory and bias errors of an estimate against a walk's reference (numpy).

The estimate lives in the estimator's own L frame (origin and heading fixed by its prior), the
reference in the reference system's; they are aligned first, spatially and optionally
temporally, as the paper does before comparing:

- spatial: a rigid transform ``p_ref ≈ R p_est + t`` in closed form (Umeyama/Horn without
  scale), either SE(2) about z (yaw + 3-D translation, the default: both frames have z up) or
  full SE(3); only samples where the reference is finite take part, so sparse references
  (footprints, NaN between them) work;
- temporal (off by default): a brute-force search of the integer sample shift of the estimate
  within ±``max_time_offset`` seconds that minimises the aligned position RMSE.

Angles in the returned dicts are in degrees, everything else SI. numpy and scipy only (no
torch): ``pdr evaluate`` runs on the core install.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pdr.data.trajectory import Trajectory
from pdr.data.walk import Walk

Align = Literal["se2", "se3"]
ALIGNMENTS: tuple[str, ...] = ("se2", "se3")


@dataclass(frozen=True)
class Alignment:
    """A rigid transform of the estimate onto the reference, ``p_ref ≈ r @ p_est + t``.

    Attributes:
        r: ``(3, 3)`` rotation (about z only for SE(2)).
        t: ``(3,)`` m translation.
        shift: samples the estimate was shifted by: sample ``k + shift`` of the estimate is
            compared with sample ``k`` of the reference.
    """

    r: np.ndarray
    t: np.ndarray
    shift: int = 0

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Transform positions ``(..., 3)``."""
        return p @ self.r.T + self.t


def align_rigid(est: np.ndarray, ref: np.ndarray, mode: Align = "se2") -> Alignment:
    """Closed-form least-squares rigid alignment of ``est`` onto ``ref`` (no scale).

    Minimises ``Σ_k |R est_k + t − ref_k|²`` over the samples where both are finite.
    SE(2): ``R = R_z(ψ)`` with ``ψ = atan2(Σ (x̃ × ỹ)_z, Σ x̃·ỹ)`` over the centred horizontal
    coordinates, ``t = ȳ − R x̄`` (its z part from the samples whose reference height is finite,
    0 if there are none, e.g. footprints without height). SE(3): Kabsch/Umeyama, SVD of the
    cross-covariance with the reflection removed.

    Args:
        est: ``(N, 3)`` m estimated positions.
        ref: ``(N, 3)`` m reference positions, NaN where absent.
        mode: ``"se2"`` or ``"se3"``.

    Raises:
        ValueError: on an unknown mode or too few finite samples (2 for SE(2), 3 for SE(3)).
    """
    if mode not in ALIGNMENTS:
        raise ValueError(f"unknown alignment {mode!r}; choose one of {', '.join(ALIGNMENTS)}")
    ok_e = np.isfinite(est).all(1)
    if mode == "se3":
        ok = ok_e & np.isfinite(ref).all(1)
        if ok.sum() < 3:
            raise ValueError(f"SE(3) alignment needs 3 samples with a 3-D reference, {ok.sum()}")
        x, y = est[ok], ref[ok]
        mx, my = x.mean(0), y.mean(0)
        u, _, vt = np.linalg.svd((y - my).T @ (x - mx))
        s = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
        r = u @ s @ vt
        return Alignment(r=r, t=my - r @ mx)
    ok = ok_e & np.isfinite(ref[:, :2]).all(1)
    if ok.sum() < 2:
        raise ValueError(f"SE(2) alignment needs 2 samples with a reference, found {ok.sum()}")
    x, y = est[ok, :2], ref[ok, :2]
    xc, yc = x - x.mean(0), y - y.mean(0)
    yaw = math.atan2(np.sum(xc[:, 0] * yc[:, 1] - xc[:, 1] * yc[:, 0]), np.sum(xc * yc))
    c, s = math.cos(yaw), math.sin(yaw)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.zeros(3)
    t[:2] = y.mean(0) - r[:2, :2] @ x.mean(0)
    ok_z = ok_e & np.isfinite(ref[:, 2])
    if ok_z.any():
        t[2] = np.mean(ref[ok_z, 2] - est[ok_z, 2])
    return Alignment(r=r, t=t)


def shift_samples(a: np.ndarray, shift: int) -> np.ndarray:
    """``a`` with sample ``k + shift`` moved to ``k`` (NaN where it runs out)."""
    out = np.full(a.shape, np.nan)
    n = a.shape[0]
    if shift >= 0:
        out[: n - shift] = a[shift:]
    else:
        out[-shift:] = a[: n + shift]
    return out


def _rmse(err: np.ndarray) -> float | None:
    """Root mean square of the finite rows of ``err (N, d)``; None if there are none."""
    ok = np.isfinite(err).all(1)
    return float(np.sqrt(np.mean(np.sum(err[ok] ** 2, axis=1)))) if ok.any() else None


def align_estimate(
    est: np.ndarray, ref: np.ndarray, mode: Align = "se2", max_shift: int = 0
) -> Alignment:
    """Spatial alignment of ``est`` onto ``ref``, and optionally temporal alignment.

    The temporal search is brute force: the integer sample shift in ``[−max_shift, max_shift]``
    whose spatial alignment gives the smallest position RMSE (horizontal for SE(2));
    ``max_shift = 0`` does no search.

    Args:
        est: ``(N, 3)`` m estimated positions.
        ref: ``(N, 3)`` m reference positions, NaN where absent.
        mode: ``"se2"`` or ``"se3"``.
        max_shift: samples.
    """
    best = None
    for shift in range(-max_shift, max_shift + 1):
        e = shift_samples(est, shift)
        try:
            al = align_rigid(e, ref, mode)
        except ValueError:
            if max_shift == 0:
                raise
            continue
        d = al.apply(e) - ref
        d = d[:, :2] if mode == "se2" else d
        err = _rmse(d)
        if best is None or err < best[0]:
            best = (err, Alignment(r=al.r, t=al.t, shift=shift))
    if best is None:
        raise ValueError("no sample shift leaves enough samples to align")
    return best[1]


def armse_2d(est: np.ndarray, ref: np.ndarray, dist: float = 0.8) -> float:
    """The 2-D average RMSE of pyshoe (Wagstaff et al. 2020, ``ins_tools/util.py``).

    Both trajectories are shifted so that they start at 0 (at the first sample with a
    reference), the estimate is rotated about z so that its first point at least ``dist`` m
    (horizontally) from the start points the same way as the reference at that sample (the
    farthest point if none is that far), and the result is the mean over samples of
    ``sqrt(mean over x, y of the squared error)``: smaller than a Euclidean RMSE by about √2.
    Samples without a reference are left out.

    Args:
        est: ``(N, 3)`` m estimated positions.
        ref: ``(N, 3)`` m reference positions, NaN where absent.
        dist: m.
    """
    ok = np.isfinite(ref[:, :2]).all(1) & np.isfinite(est[:, :2]).all(1)
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        raise ValueError("ARMSE needs at least 2 samples with a reference")
    e = est[idx, :2] - est[idx[0], :2]
    r = ref[idx, :2] - ref[idx[0], :2]
    d = np.hypot(e[:, 0], e[:, 1])
    far = np.flatnonzero(d >= dist)
    j = far[0] if far.size else int(np.argmax(d))
    ang = math.atan2(r[j, 1], r[j, 0]) - math.atan2(e[j, 1], e[j, 0])
    c, s = math.cos(ang), math.sin(ang)
    e = e @ np.array([[c, s], [-s, c]])
    return float(np.mean(np.sqrt(np.mean((e - r) ** 2, axis=1))))


def _euler_from_matrix(m: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad, z-y-x convention) of rotation matrices ``(N, 3, 3)``."""
    roll = np.arctan2(m[:, 2, 1], m[:, 2, 2])
    pitch = -np.arcsin(np.clip(m[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(m[:, 1, 0], m[:, 0, 0])
    return np.stack((roll, pitch, yaw), axis=1)


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` of quaternions ``(N, 4)`` (scalar first, normalised)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, dtype=float)[:, [1, 2, 3, 0]]).as_matrix()


def euler_zyx(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad, z-y-x convention) of quaternions q^LB ``(N, 4)``, ``(N, 3)``."""
    return _euler_from_matrix(_quat_to_matrix(q))


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [−π, π)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def orientation_error(q_est: np.ndarray, q_ref: np.ndarray, r_align: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw differences (rad, wrapped) of the aligned estimate and the reference.

    Args:
        q_est: ``(N, 4)`` estimated q^LB.
        q_ref: ``(N, 4)`` reference q^LB, NaN where absent.
        r_align: ``(3, 3)`` rotation of the spatial alignment, applied to the estimate.

    Returns:
        ``(N, 3)`` rad, NaN where either is absent (or a zero quaternion).
    """
    ok = np.isfinite(q_est).all(1) & np.isfinite(q_ref).all(1)
    ok &= (np.linalg.norm(np.nan_to_num(q_est), axis=1) > 0) & (
        np.linalg.norm(np.nan_to_num(q_ref), axis=1) > 0
    )  # a zero quaternion is no orientation (scipy refuses it)
    out = np.full((q_est.shape[0], 3), np.nan)
    if ok.any():
        m = _quat_to_matrix(q_est[ok])
        est = _euler_from_matrix(np.einsum("ij,njk->nik", r_align, m))
        out[ok] = wrap_angle(est - euler_zyx(q_ref[ok]))
    return out


def path_length(p: np.ndarray) -> float:
    """Horizontal length (m) of the polyline through the finite rows of ``p (N, ≥2)``."""
    xy = p[np.isfinite(p[:, :2]).all(1), :2]
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T))) if len(xy) > 1 else 0.0


def bias_rmse(est: np.ndarray, true: np.ndarray) -> list[float]:
    """Per-sensor RMSE over the finite samples and axes of ``est`` vs ``true``, ``(T, K, 3)``.

    NaN for a sensor without a finite difference (e.g. one the reader dropped as dead).
    """
    d2 = (est - true) ** 2
    ok = np.isfinite(d2)
    n = ok.sum(axis=(0, 2))
    total = np.where(ok, d2, 0.0).sum(axis=(0, 2))
    return [float(np.sqrt(s / c)) if c else float("nan") for s, c in zip(total, n, strict=True)]


def evaluate(
    walk: Walk, traj: Trajectory, align: Align = "se2", max_time_offset: float = 0.0
) -> dict:
    """All metrics of an estimated trajectory against the walk's reference, JSON-ready.

    Args:
        walk: the walk, with ``ref_p`` (dense or sparse), optionally ``ref_q``, ``bias_g``,
            ``bias_a``.
        traj: the estimate, one row per sample of the walk.
        align: spatial alignment, ``"se2"`` (yaw + translation) or ``"se3"``.
        max_time_offset: s; > 0 searches the estimate's time shift within ± this.

    Returns:
        A dict: ``walk``, ``n_samples``, ``duration_s``; ``loop_closure_m`` and
        ``loop_closure_pct`` (``|p_end − p_start|`` of the estimate, and as % of the distance);
        ``distance_m`` (horizontal path length of the reference, else of the estimate); with a
        position reference: ``align``, ``align_yaw_deg``, ``align_t_m``, ``time_offset_s``,
        ``ate_rmse_m`` (3-D RMSE after alignment; None without reference heights),
        ``ate_rmse_2d_m``, ``final_error_m`` and ``final_error_pct`` (at the last reference
        sample), ``armse_2d_m`` (:func:`armse_2d`); with a reference orientation
        ``roll_rmse_deg``, ``pitch_rmse_deg``, ``heading_rmse_deg``; with true biases and
        estimated ones ``bias_g_rmse_rad_s`` and ``bias_a_rmse_m_s2`` (one value per sensor).

    Raises:
        ValueError: if the trajectory's length differs from the walk's, or on a bad alignment.
    """
    if traj.p_l.shape[0] != walk.n_samples:
        raise ValueError(
            f"the trajectory has {traj.p_l.shape[0]} samples, the walk {walk.n_samples}"
        )
    p = traj.p_l
    out: dict = {"walk": walk.name, "n_samples": walk.n_samples, "duration_s": walk.duration}
    has_ref = walk.ref_p is not None and np.isfinite(walk.ref_p[:, :2]).all(1).sum() >= 2
    dist = path_length(walk.ref_p) if has_ref else path_length(p)
    loop = float(np.linalg.norm(p[-1] - p[0]))
    out.update(
        distance_m=dist,
        loop_closure_m=loop,
        loop_closure_pct=100.0 * loop / dist if dist > 0 else None,
    )
    if has_ref:
        ref = walk.ref_p
        max_shift = int(round(max_time_offset * walk.rate)) if max_time_offset > 0 else 0
        al = align_estimate(p, ref, align, max_shift)
        pa = al.apply(shift_samples(p, al.shift))
        err = pa - ref
        last = int(np.flatnonzero(np.isfinite(ref[:, :2]).all(1) & np.isfinite(pa).all(1))[-1])
        final = err[last] if np.isfinite(err[last]).all() else err[last, :2]
        final_m = float(np.linalg.norm(final))
        out.update(
            align=align,
            align_yaw_deg=math.degrees(math.atan2(al.r[1, 0], al.r[0, 0])),
            align_t_m=al.t.tolist(),
            time_offset_s=float(al.shift * np.median(np.diff(walk.t))),
            ate_rmse_m=_rmse(err),
            ate_rmse_2d_m=_rmse(err[:, :2]),
            final_error_m=final_m,
            final_error_pct=100.0 * final_m / dist if dist > 0 else None,
            armse_2d_m=armse_2d(shift_samples(p, al.shift), ref),
        )
        if walk.ref_q is not None:
            q = shift_samples(traj.q_lb, al.shift)
            oe = orientation_error(q, walk.ref_q, al.r)
            for j, name in enumerate(("roll", "pitch", "heading")):
                rm = _rmse(oe[:, j : j + 1])
                out[f"{name}_rmse_deg"] = None if rm is None else math.degrees(rm)
    if walk.bias_g is not None and traj.b_g is not None:
        out["bias_g_rmse_rad_s"] = bias_rmse(traj.b_g, walk.bias_g)
    if walk.bias_a is not None and traj.b_a is not None:
        out["bias_a_rmse_m_s2"] = bias_rmse(traj.b_a, walk.bias_a)
    return out
