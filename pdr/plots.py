"""Figures of an estimated trajectory against a walk's reference (the paper's Figs. 3–5).

matplotlib is the optional extra ``plot`` (``pip install pdr[plot]``); it is imported only when
a figure is drawn, through its object-oriented API with the Agg canvas (no pyplot, no global
backend change). Every PNG is written atomically.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pdr.data.atomic import atomic_path
from pdr.data.trajectory import Trajectory
from pdr.data.walk import Walk
from pdr.errors import PdrError
from pdr.metrics import Align, Alignment, align_estimate, orientation_error, shift_samples

AXES = "xyz"
COLORS = ("tab:blue", "tab:orange", "tab:green")  # x, y, z as in the paper's Fig. 5


def _figure(nrows: int, ncols: int, size: tuple[float, float], **kwargs):
    """A matplotlib Figure (Agg canvas) and its axes; PdrError if matplotlib is missing."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise PdrError(
            "plotting needs matplotlib: install the 'plot' extra (pip install 'pdr[plot]')"
        ) from None
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, squeeze=False, **kwargs)


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    return path


def _has_ref(walk: Walk) -> bool:
    return walk.ref_p is not None and np.isfinite(walk.ref_p[:, :2]).all(1).sum() >= 2


def _aligned(walk: Walk, traj: Trajectory, align: Align) -> tuple[np.ndarray, Alignment | None]:
    """The estimated positions in the reference frame (as they are without a reference)."""
    if not _has_ref(walk):
        return traj.p_l, None
    al = align_estimate(traj.p_l, walk.ref_p, align)
    return al.apply(shift_samples(traj.p_l, al.shift)), al


def plot_trajectory(walk: Walk, traj: Trajectory, path: str | Path, align: Align = "se2") -> Path:
    """Planar trajectory: estimate (aligned) vs reference, stance samples marked (Fig. 3).

    Args:
        walk: the walk (its reference, where present, is drawn in grey).
        traj: the estimate; its ``stance`` mask (else the walk's labels) marks the samples
            where the zero-velocity updates applied.
        path: the PNG to write.
        align: ``"se2"`` or ``"se3"``, the alignment of the estimate to the reference.

    Returns:
        ``path``.
    """
    p, _ = _aligned(walk, traj, align)
    fig, ax = _figure(1, 1, (7.0, 6.0))
    ax = ax[0, 0]
    if _has_ref(walk):
        ref = walk.ref_p
        ok = np.isfinite(ref[:, :2]).all(1)
        if ok.mean() > 0.5:
            ax.plot(ref[:, 0], ref[:, 1], color="0.6", lw=2.5, label="reference")
        else:
            ax.plot(ref[ok, 0], ref[ok, 1], "s", color="0.5", ms=5, label="reference")
    ax.plot(p[:, 0], p[:, 1], ".", color="tab:blue", ms=1.5, label="estimate")
    stance = traj.stance if traj.stance is not None else walk.stance
    if stance is not None:
        s = np.asarray(stance, bool)
        ax.plot(p[s, 0], p[s, 1], ".", color="tab:red", ms=3, label="stance (ZUPT)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{walk.name}: planar trajectory")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", markerscale=3)
    return _save(fig, path)


def plot_errors(walk: Walk, traj: Trajectory, path: str | Path, align: Align = "se2") -> Path:
    """Position error (x, y, z) and orientation error (roll, pitch, yaw) vs time (Fig. 4).

    The orientation panel is drawn where the walk has a reference orientation.

    Args:
        walk: the walk, with a position reference.
        traj: the estimate.
        path: the PNG to write.
        align: ``"se2"`` or ``"se3"``.

    Returns:
        ``path``.

    Raises:
        PdrError: if the walk has no position reference.
    """
    if not _has_ref(walk):
        raise PdrError(f"{walk.name}: no reference positions, so no errors to plot")
    p, al = _aligned(walk, traj, align)
    err = p - walk.ref_p
    t = walk.t - walk.t[0]
    has_q = walk.ref_q is not None and np.isfinite(walk.ref_q).all(1).any()
    fig, axes = _figure(2 if has_q else 1, 1, (9.0, 6.5 if has_q else 3.5), sharex=True)
    sparse = np.isfinite(walk.ref_p[:, :2]).all(1).mean() <= 0.5
    style = dict(marker="o", ls="-", ms=3) if sparse else dict(lw=1)
    ax = axes[0, 0]
    for j in range(3):
        ok = np.isfinite(err[:, j])
        if ok.any():
            ax.plot(t[ok], 100 * err[ok, j], color=COLORS[j], label=AXES[j], **style)
    ax.set_ylabel("position error (cm)")
    ax.set_title(f"{walk.name}: estimate − reference ({align} aligned)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    if has_q:
        q = shift_samples(traj.q_lb, al.shift)
        oe = np.degrees(orientation_error(q, walk.ref_q, al.r))
        ax = axes[1, 0]
        for j, name in enumerate(("roll", "pitch", "yaw")):
            ax.plot(t, oe[:, j], color=COLORS[j], lw=1, label=name)
        ax.set_ylabel("orientation error (deg)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")
    axes[-1, 0].set_xlabel("time (s)")
    return _save(fig, path)


def plot_biases(walk: Walk, traj: Trajectory, path: str | Path) -> Path:
    """Estimated vs true biases per sensor and axis, with ±2σ bands (Fig. 5).

    One row per sensor, gyroscopes left, accelerometers right; solid estimated, dashed true
    (where the walk has them), shaded ±2σ where ``traj.std`` has ``std_bg{i}_x``… columns.

    Args:
        walk: the walk (true biases optional).
        traj: the estimate, with ``b_g`` and/or ``b_a``.
        path: the PNG to write.

    Returns:
        ``path``.

    Raises:
        PdrError: if the trajectory has no bias estimates.
    """
    kinds = [
        (name, est, true, scale, unit)
        for name, est, true, scale, unit in (
            ("g", traj.b_g, walk.bias_g, 180 / math.pi, "gyro bias (deg/s)"),
            ("a", traj.b_a, walk.bias_a, 1.0, "accelerometer bias (m/s²)"),
        )
        if est is not None
    ]
    if not kinds:
        raise PdrError("the trajectory has no bias estimates to plot")
    n_s = kinds[0][1].shape[1]
    t = traj.t - traj.t[0]
    fig, axes = _figure(n_s, len(kinds), (5.5 * len(kinds), 2.2 * n_s + 0.8), sharex=True)
    for c, (name, est, true, scale, unit) in enumerate(kinds):
        for i in range(n_s):
            ax = axes[i, c]
            for j in range(3):
                y = scale * est[:, i, j]
                ax.plot(t, y, color=COLORS[j], lw=1.2, label=f"{AXES[j]}")
                std = traj.std.get(f"std_b{name}{i}_{AXES[j]}")
                if std is not None:
                    ax.fill_between(t, y - 2 * scale * std, y + 2 * scale * std,
                                    color=COLORS[j], alpha=0.15, lw=0)  # fmt: skip
                if true is not None:
                    ax.plot(t, scale * true[:, i, j], color=COLORS[j], ls="--", lw=1)
            ax.set_ylabel(f"sensor {i}")
            ax.grid(True, alpha=0.3)
        axes[0, c].set_title(unit + (" — dashed: true" if true is not None else ""))
        axes[-1, c].set_xlabel("time (s)")
    axes[0, 0].legend(loc="best", ncol=3, fontsize="small")
    return _save(fig, path)


def plot_all(walk: Walk, traj: Trajectory, out_dir: str | Path, align: Align = "se2") -> list[Path]:
    """Write the figures of :func:`plot_trajectory`, :func:`plot_errors`, :func:`plot_biases`.

    ``out_dir/trajectory.png`` always, ``errors.png`` where the walk has a position reference,
    ``biases.png`` where the trajectory has bias estimates.

    Returns:
        The paths written.
    """
    out = Path(out_dir)
    paths = [plot_trajectory(walk, traj, out / "trajectory.png", align)]
    if _has_ref(walk):
        paths.append(plot_errors(walk, traj, out / "errors.png", align))
    if traj.b_g is not None or traj.b_a is not None:
        paths.append(plot_biases(walk, traj, out / "biases.png"))
    return paths
