"""Walks in, smoothed trajectories out: the public entry points of the smoother.

:func:`smooth_batch` works on a padded :class:`~pdr.data.walk.WalkBatch` (tensors, any device);
:func:`smooth` takes a list of :class:`~pdr.data.walk.Walk` and returns one
:class:`SmoothResult` per walk with a :class:`~pdr.data.trajectory.Trajectory`.

Initial guess (``initial`` of the config): ``strapdown`` (default), the strapdown integration
with tilt from gravity at every stance phase and the velocity de-drifted to zero at every stance
sample (:func:`pdr.smooth.start.strapdown_start`, no loop over samples), or ``ekf``, the
ZUPT-aided EKF (:func:`pdr.ekf.run_ekf`) with the same stance mask, its body-frame biases mapped
into every sensor frame (``b_S,i = R_SB,i b_B``) and α_B the finite difference of its ω_B. Either
is shifted and turned about L's z axis so that it starts at p = 0 with zero heading (the gauge
fixed by the prior). A walk longer than 1.5 × ``start_window_s`` starts from the smoother's own
estimates of overlapping windows instead (:func:`windowed_start`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from pdr.data.resample import regular_times
from pdr.data.trajectory import Trajectory
from pdr.data.validate import WalkFormatWarning
from pdr.data.walk import Walk, WalkBatch, to_batch
from pdr.detect.postprocess import run_durations, runs
from pdr.detect.registry import stance_mask
from pdr.ekf import run_ekf
from pdr.errors import PdrError
from pdr.geometry.quaternion import quat_mul, quat_rotate, quat_yaw, so3_exp
from pdr.smooth.config import InitialGuess, SmootherConfig
from pdr.smooth.problem import build_problem
from pdr.smooth.solver import IterationInfo, Status, levenberg_marquardt
from pdr.smooth.start import angular_acceleration, strapdown_start
from pdr.smooth.state import SmootherState
from pdr.smooth.uncertainty import Marginals, determination, marginals, system_factor

Tensor = torch.Tensor

#: IRLS weights below which a robust factor's block counts as down-weighted / overruled (for
#: Cauchy: residuals above 1 and 3 scales; for Huber: above 2 and 10 scales).
DOWN_WEIGHTED, OVERRULED = 0.5, 0.1
#: A walk needs at least MIN_STANCE_PHASES stance phases of at least MIN_STANCE_S each: one
#: phase (or a few samples) leaves the velocity, and so the drift, unconstrained between them.
MIN_STANCE_PHASES, MIN_STANCE_S = 2, 0.05
#: s: a gap in the samples longer than UNOBSERVED_GAP_S leaves the motion in it unobserved (the
#: positions after it can be off by the distance walked), unless both its ends are stance and it
#: is shorter than MIN_SWING_S, too short for the foot to lift and land again (a swing takes
#: ~0.4 s walking, ~0.3 s running).
UNOBSERVED_GAP_S, MIN_SWING_S = 0.1, 0.25


@dataclass
class SmootherOutput:
    """Batch-level result of :func:`smooth_batch`.

    Attributes:
        state: the estimate ``(B, N, ...)`` (padded nodes hold arbitrary values).
        status: per walk; reason: which stopping rule ended it.
        iterations: per walk.
        cost_history: per walk, cost at the start and after every accepted step.
        timings: seconds (``residuals_jacobians``, ``assembly``, ``linear_solve``,
            ``uncertainty``, ``total``), for the whole batch.
        std: marginal standard deviations.
        bias_ratio: ``{"b_g": (B, K, 3), "b_a": (B, K, 3)}`` median marginal std over prior std.
        weak: same keys, bool: weakly determined biases (ratio > ``weak_ratio``).
        robust: per robust factor (``"zero_velocity"``, …; empty without a robust loss),
            ``(B, 3)`` counts of its active blocks at the estimate: all, down-weighted (IRLS
            weight < :data:`DOWN_WEIGHTED`) and overruled (< :data:`OVERRULED`).
    """

    state: SmootherState
    status: list[Status]
    reason: list[str]
    iterations: list[int]
    cost_history: list[list[float]]
    timings: dict[str, float]
    std: Marginals
    bias_ratio: dict[str, Tensor]
    weak: dict[str, Tensor]
    robust: dict[str, Tensor]


@dataclass
class SmoothResult:
    """Result for one walk.

    Attributes:
        trajectory: the estimate with ``std_*`` columns.
        status, reason, iterations, cost_history: see :class:`SmootherOutput`.
        timings: of the whole batch the walk was solved in.
        determined: per bias, the ratio of its marginal std to its prior std and which
            (``"ba1_x"``, …) are weakly determined.
        robust: per robust factor, ``{"rows", "down_weighted", "overruled"}`` block counts
            (see :class:`SmootherOutput`); empty without a robust loss.
        dropped_sensors: sensors left out (dropped by the reader, or without any reading):
            their biases and bias std columns are NaN and not in ``determined``.
        unobserved_gaps: ``[t_before, t_after]`` (s) of every gap in the samples that leaves
            motion unobserved (:func:`unobserved_gaps`).
    """

    trajectory: Trajectory
    status: Status
    reason: str
    iterations: int
    cost_history: list[float]
    timings: dict[str, float]
    determined: dict
    robust: dict
    dropped_sensors: list[int] = field(default_factory=list)
    unobserved_gaps: list[list[float]] = field(default_factory=list)


def _sub_batch(batch: WalkBatch, i: int) -> WalkBatch:
    """Walk ``i`` of a batch as a batch of one (shared geometry kept)."""

    def one(x):
        return x if x is None else x[i : i + 1]

    return dataclasses.replace(
        batch, t=one(batch.t), gyr=one(batch.gyr), acc=one(batch.acc), mask=one(batch.mask),
        lengths=one(batch.lengths), stance=one(batch.stance),
    )  # fmt: skip


def initial_state(
    batch: WalkBatch, stance: Tensor, gravity: Tensor, method: InitialGuess = "strapdown"
) -> SmootherState:
    """The smoother's initial state, gauge aligned (see the module docstring).

    Args:
        batch: the walks.
        stance: ``(B, N)`` bool.
        gravity: ``(B,)`` m/s².
        method: ``"strapdown"`` or ``"ekf"``.
    """
    if method == "strapdown":
        return align_gauge(strapdown_start(batch, stance, gravity))
    g = gravity.tolist()
    if len(set(g)) == 1:
        results = [run_ekf(batch, stance, gravity=g[0])]
    else:
        results = [run_ekf(_sub_batch(batch, i), stance[i : i + 1], gravity=g[i])
                   for i in range(len(g))]  # fmt: skip
    cat = {name: torch.cat([getattr(r, name) for r in results]).to(batch.t)
           for name in ("p_l", "v_l", "a_l", "q_lb", "omega_b", "b_g", "b_a")}  # fmt: skip
    r_sb = batch.r_sb
    state = SmootherState(
        p_l=cat["p_l"], v_l=cat["v_l"], a_l=cat["a_l"], q_lb=cat["q_lb"], omega_b=cat["omega_b"],
        alpha_b=angular_acceleration(cat["omega_b"], batch.t, batch.mask),
        b_g=torch.einsum("kij,btj->btki", r_sb, cat["b_g"]),
        b_a=torch.einsum("kij,btj->btki", r_sb, cat["b_a"]),
    )  # fmt: skip
    return align_gauge(state)


def align_gauge(state: SmootherState) -> SmootherState:
    """Shift and turn a state about L's z axis so that it starts at p = 0 with zero heading."""
    origin = torch.zeros_like(state.p_l[:, :1])
    return _turn_about_z(state, -quat_yaw(state.q_lb[:, 0]), 0, origin)


def _turn_about_z(state: SmootherState, yaw: Tensor, k: int, p_k: Tensor) -> SmootherState:
    """``state`` turned by ``yaw (B,)`` rad about L's z axis, its sample ``k`` moved to ``p_k``.

    ``p_k``: ``(B, 1, 3)`` m; the body-frame variables are unchanged.
    """
    phi = torch.zeros(yaw.shape[0], 3, dtype=yaw.dtype, device=yaw.device)
    phi[:, 2] = yaw
    qz = so3_exp(phi)[:, None]

    def turn(v: Tensor) -> Tensor:
        return quat_rotate(qz.expand(*v.shape[:-1], 4), v)

    return dataclasses.replace(
        state, p_l=turn(state.p_l - state.p_l[:, k : k + 1]) + p_k, v_l=turn(state.v_l),
        a_l=turn(state.a_l), q_lb=quat_mul(qz.expand_as(state.q_lb), state.q_lb),
    )  # fmt: skip


def windowed_start(
    batch: WalkBatch, stance: Tensor, gravity: Tensor, config: SmootherConfig, x0: SmootherState
) -> SmootherState:
    """``x0`` with every walk longer than 1.5 × ``start_window_s`` replaced by windowed estimates.

    The walk is cut into windows of ``start_window_s`` overlapping by ``start_overlap_s``; each
    is smoothed on its own (LM from its ``config.initial`` guess, no marginals), turned about
    z and shifted to the estimate so far at the middle of the overlap (position and heading
    equal there), and takes over from there. The LM of the whole walk then starts from it.

    Args:
        batch: the walks.
        stance: ``(B, N)`` stance weights.
        gravity: ``(B,)`` m/s².
        config: the settings (``start_window_s``, ``start_overlap_s``, the solver's).
        x0: the whole-walk initial state (kept for the shorter walks).
    """
    window, overlap = config.start_window_s, config.start_overlap_s
    span = batch.t.max(1).values - batch.t[:, 0]  # padding repeats the last time
    long = [i for i in range(len(span)) if float(span[i]) > 1.5 * window]
    if not long:
        return x0
    out = {f.name: getattr(x0, f.name).clone() for f in dataclasses.fields(x0)}
    for i in long:
        n = int(batch.lengths[i])
        t = batch.t[i, :n]
        spliced: SmootherState | None = None
        for lo, hi, splice in _windows(t, window, overlap):
            one = _sub_batch(batch, i)
            one = dataclasses.replace(
                one, t=one.t[:, lo:hi], gyr=one.gyr[:, lo:hi], acc=one.acc[:, lo:hi],
                mask=one.mask[:, lo:hi], lengths=torch.full_like(one.lengths, hi - lo),
                stance=None if one.stance is None else one.stance[:, lo:hi],
            )  # fmt: skip
            w_stance = stance[i : i + 1, lo:hi]
            xw = initial_state(one, stance_mask(w_stance), gravity[i : i + 1], config.initial)
            problem = build_problem(one, w_stance, gravity[i : i + 1], xw.q_lb[:, 0], config)
            state = levenberg_marquardt(problem, xw, config.solver).state
            if spliced is None:
                spliced = state
                continue
            state = _match_at(state, splice - lo, spliced, splice)
            spliced = SmootherState(**{
                f.name: torch.cat((getattr(spliced, f.name)[:, : splice],
                                   getattr(state, f.name)[:, splice - lo :]), 1)
                for f in dataclasses.fields(state)
            })  # fmt: skip
        for name, value in out.items():
            value[i, :n] = getattr(spliced, name)[0]
    return SmootherState(**out)


def _windows(t: Tensor, window: float, overlap: float) -> list[tuple[int, int, int]]:
    """``(lo, hi, splice)`` sample ranges of overlapping windows covering times ``t``.

    Each window spans ``window`` s (the last one up to the end: at most 1.5 ``window``), the
    next starts ``overlap`` s before its end; ``splice`` is the sample in the middle of the
    overlap of a window with the one before (0 for the first).
    """
    times = t.cpu().numpy()
    out, lo, splice = [], 0, 0
    while True:
        end = times[lo] + window
        if times[-1] - end <= 0.5 * window:
            out.append((lo, len(times), splice))
            return out
        hi = int(np.searchsorted(times, end))
        out.append((lo, hi, splice))
        next_lo = int(np.searchsorted(times, end - overlap))
        splice = int(np.searchsorted(times, end - 0.5 * overlap))
        lo = next_lo


def _match_at(state: SmootherState, k: int, ref: SmootherState, j: int) -> SmootherState:
    """``state`` turned about z and shifted: sample ``k`` at ``ref``'s sample ``j``'s pose.

    Position and heading equal there.
    """
    yaw = quat_yaw(ref.q_lb[:, j]) - quat_yaw(state.q_lb[:, k])
    return _turn_about_z(state, yaw, k, ref.p_l[:, j : j + 1])


def smooth_batch(
    batch: WalkBatch,
    stance: Tensor,
    config: SmootherConfig | None = None,
    *,
    gravity: Tensor | None = None,
    initial: SmootherState | None = None,
    callback: Callable[[IterationInfo], None] | None = None,
) -> SmootherOutput:
    """Smooth B walks at once on the batch's device and dtype.

    The batch's times and ``stance`` are used as given: ``config.time_stamps`` acts in
    :func:`smooth`, ``config.stance.learned_threshold`` where a detector's mask is made
    (:func:`pdr.pipeline.walk_stance`).

    Args:
        batch: the walks, padded.
        stance: ``(B, N)`` stance weight in [0, 1] (a 0/1 mask, or probabilities for soft
            pseudo-measurements).
        config: settings; None = defaults.
        gravity: ``(B,)`` m/s²; None = ``config.gravity`` for every walk.
        initial: the initial state; None = :func:`initial_state` of ``config.initial``. Its
            first sample's roll and pitch are the orientation prior's reference (heading 0).
        callback: called after every LM iteration.
    """
    cfg = config or SmootherConfig()
    threads = cfg.solver.num_threads if batch.t.device.type == "cpu" else 0
    with torch_threads(threads):
        return _smooth_batch(batch, stance, cfg, gravity, initial, callback)


@contextlib.contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """Run with ``count`` torch CPU threads (0: unchanged), then restore the previous count."""
    before = torch.get_num_threads()
    if count:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _smooth_batch(
    batch: WalkBatch,
    stance: Tensor,
    cfg: SmootherConfig,
    gravity: Tensor | None,
    initial: SmootherState | None,
    callback: Callable[[IterationInfo], None] | None,
) -> SmootherOutput:
    b = batch.t.shape[0]
    if gravity is None:
        gravity = torch.full((b,), cfg.gravity, dtype=batch.t.dtype, device=batch.t.device)
    stance = stance.to(batch.t) * batch.mask
    x0 = initial
    if x0 is None:
        x0 = initial_state(batch, stance_mask(stance), gravity, cfg.initial)
        x0 = windowed_start(batch, stance, gravity, cfg, x0)
    q_ref = align_gauge(x0).q_lb[:, 0]
    problem = build_problem(batch, stance, gravity, q_ref, cfg)
    res = levenberg_marquardt(problem, x0, cfg.solver, callback)
    start = time.perf_counter()
    factor = res.last_factor
    if factor is None:
        factor = system_factor(res.linearization, cfg.solver.linear_solver)
    std = marginals(factor, res.state)
    del factor
    ratio, weak = {}, {}
    for name, sigma, s in (("b_g", cfg.prior.sigma_bias_gyr, std.b_g),
                           ("b_a", cfg.prior.sigma_bias_acc, std.b_a)):  # fmt: skip
        ratio[name], weak[name] = determination(s, batch.mask, sigma, cfg.weak_ratio)
    timings = dict(res.timings)
    timings["uncertainty"] = time.perf_counter() - start
    timings["total"] += timings["uncertainty"]
    robust = {
        name: torch.stack([active.sum(-1), (active & (w < DOWN_WEIGHTED)).sum(-1),
                           (active & (w < OVERRULED)).sum(-1)], -1)
        for name, (w, active) in problem.robust_weights(res.state).items()
    }  # fmt: skip
    return SmootherOutput(res.state, res.status, res.reason, res.iterations, res.cost_history,
                          timings, std, ratio, weak, robust)  # fmt: skip


_AXES = ("x", "y", "z")


def dropped_sensors(walk: Walk) -> list[int]:
    """The walk's dropped sensors and those without a single finite reading."""
    silent = ~(np.isfinite(walk.gyr).any(axis=(0, 2)) | np.isfinite(walk.acc).any(axis=(0, 2)))
    return sorted(set(walk.dropped_sensors) | set(np.flatnonzero(silent).tolist()))


def trajectory_rows(
    state: SmootherState,
    std: Marginals,
    i: int,
    rows: slice,
    t: np.ndarray,
    stance: np.ndarray,
    dropped: Sequence[int] = (),
) -> Trajectory:
    """Nodes ``rows`` of walk ``i`` as a trajectory with its ``std_*`` columns.

    ``t``, ``stance``: those rows' times (s) and stance weights; a ``dropped`` sensor's biases
    and their std are NaN. Without a positive definite H (``std.ok`` False) no std columns.
    """

    def np_(x: Tensor) -> np.ndarray:
        return x[i, rows].detach().cpu().numpy().astype(np.float64)

    out = {}
    if bool(std.ok[i]):
        for j, axis in enumerate(_AXES):
            out[f"std_p{axis}"] = np_(std.p_l[..., j])
        out["std_yaw"] = np_(std.yaw)
        for name, key in (("bg", std.b_g), ("ba", std.b_a)):
            for k in range(state.n_sensors):
                for j, axis in enumerate(_AXES):
                    out[f"std_{name}{k}_{axis}"] = np_(key[:, :, k, j])
                    if k in dropped:
                        out[f"std_{name}{k}_{axis}"][:] = np.nan
    b_g, b_a = np_(state.b_g), np_(state.b_a)
    b_g[:, list(dropped)] = np.nan
    b_a[:, list(dropped)] = np.nan
    return Trajectory(
        t=np.array(t, dtype=np.float64), p_l=np_(state.p_l), q_lb=np_(state.q_lb),
        v_l=np_(state.v_l), b_g=b_g, b_a=b_a, stance=stance_mask(np.asarray(stance)), std=out,
    )  # fmt: skip


def _walk_result(out: SmootherOutput, i: int, walk: Walk, stance: np.ndarray) -> SmoothResult:
    """Cut walk ``i`` out of a batch result; a dropped sensor's biases become NaN."""
    dropped = dropped_sensors(walk)
    traj = trajectory_rows(out.state, out.std, i, slice(0, walk.n_samples), walk.t, stance,
                           dropped)  # fmt: skip
    determined: dict = {"covariance_ok": bool(out.std.ok[i]), "ratio": {}, "weakly_determined": []}
    for name, col in (("b_g", "bg"), ("b_a", "ba")):
        ratio = out.bias_ratio[name][i].cpu().numpy()
        weak = out.weak[name][i].cpu().numpy()
        for k in (k for k in range(walk.n_sensors) if k not in dropped):
            for j, axis in enumerate(_AXES):
                key = f"{col}{k}_{axis}"
                determined["ratio"][key] = float(ratio[k, j])
                if weak[k, j]:
                    determined["weakly_determined"].append(key)
    keys = ("rows", "down_weighted", "overruled")
    robust = {name: dict(zip(keys, map(int, c[i].tolist()), strict=True))
              for name, c in out.robust.items()}  # fmt: skip
    return SmoothResult(traj, out.status[i], out.reason[i], out.iterations[i],
                        out.cost_history[i], out.timings, determined, robust,
                        dropped)  # fmt: skip


def stance_phases(t: np.ndarray, stance: np.ndarray) -> int:
    """Number of runs of ``stance`` lasting at least :data:`MIN_STANCE_S`.

    Durations as :func:`pdr.detect.postprocess.run_durations` (each sample stands for the
    interval up to the next one).
    """
    starts, stops = runs(stance)
    return int(np.sum(run_durations(t, starts, stops) >= MIN_STANCE_S * (1 - 1e-9)))


def unobserved_gaps(t: np.ndarray, stance: np.ndarray) -> list[list[float]]:
    """``[t_before, t_after]`` of the gaps in the samples that leave motion unobserved.

    Those longer than :data:`UNOBSERVED_GAP_S`, except gaps shorter than :data:`MIN_SWING_S`
    between two stance samples (the foot rests through them).
    """
    dt = np.diff(t)
    resting = stance[:-1] & stance[1:] & (dt < MIN_SWING_S)
    k = np.flatnonzero((dt > UNOBSERVED_GAP_S) & ~resting)
    return [[float(t[i]), float(t[i + 1])] for i in k]


def warn_gaps(name: str, gaps: list[list[float]], listed_in: str = 'report.json "unobserved_gaps"'
              ) -> None:  # fmt: skip
    """One warning (:class:`WalkFormatWarning`) naming the walk's unobserved gaps, if any.

    ``listed_in``: where the output lists them, for the message.
    """
    if not gaps:
        return
    longest = max(b - a for a, b in gaps)
    listed = ", ".join(f"{a:.6g}–{b:.6g} s" for a, b in gaps[:5]) + (", …" if len(gaps) > 5 else "")
    warnings.warn(
        f"{name}: {len(gaps)} gap(s) in the samples longer than {UNOBSERVED_GAP_S:g} s where the "
        f"foot may move (t = {listed}; the longest {longest:.3g} s): the motion in them is not "
        f"observed, so the positions after a gap can be off by the distance walked in it "
        f"({listed_in})",
        WalkFormatWarning,
        stacklevel=3,
    )


def smooth(
    walks: list[Walk],
    stances: list[np.ndarray] | None = None,
    config: SmootherConfig | None = None,
    *,
    soft: bool = False,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float64,
    callback: Callable[[IterationInfo], None] | None = None,
) -> list[SmoothResult]:
    """Smooth walks of one array geometry in one batch.

    Args:
        walks: B walks (lengths may differ).
        stances: per walk ``(T,)`` stance masks (bool/0-1) or, with ``soft``, probabilities;
            None uses the walks' ``stance`` labels.
        config: settings; None = defaults. A walk's meta.json ``gravity`` wins over
            ``config.gravity``; ``config.time_stamps`` says which sample periods are used (the
            results carry the walk's own time stamps either way).
        soft: weight the pseudo-measurements by √p_stance instead of thresholding at 0.5.
        device: torch device (default CPU).
        dtype: float64 (default) or float32: the state, residuals and Jacobians in that dtype,
            the system in float64 (:mod:`pdr.smooth.problem`). float32 agrees with float64 to
            µm on walks of a few seconds, but its residuals lose the metres-large positions'
            last digits: on a 50 s pyshoe walk (10,120 samples) it converged 10 mm away.
        callback: called after every LM iteration.

    Raises:
        PdrError: a walk without stance information, with no stance sample at all, or with
            fewer than :data:`MIN_STANCE_PHASES` stance phases of :data:`MIN_STANCE_S`.
    """
    cfg = config or SmootherConfig()
    if stances is None:
        missing = [w.name for w in walks if w.stance is None]
        if missing:
            raise PdrError(f"walk(s) {', '.join(missing)} have no stance labels: pass a mask")
        stances = [w.stance for w in walks]
    weights = []
    for w, s in zip(walks, stances, strict=True):
        s = np.asarray(s, dtype=np.float64)
        if len(s) != w.n_samples:
            raise PdrError(f"{w.name}: stance has {len(s)} samples, the walk has {w.n_samples}")
        s = np.clip(s, 0.0, 1.0) if soft else stance_mask(s).astype(np.float64)
        if not stance_mask(s).any():
            raise PdrError(
                f"{w.name}: no stance phase at all; the smoother needs zero-velocity samples "
                "(check the detector or its threshold)"
            )
        if (n := stance_phases(w.t, stance_mask(s))) < MIN_STANCE_PHASES:
            raise PdrError(
                f"{w.name}: {n} stance phase(s) of at least {MIN_STANCE_S * 1e3:g} ms; the "
                f"smoother needs {MIN_STANCE_PHASES} or more to constrain the drift between "
                "them (check the detector or its threshold)"
            )
        weights.append(s)
    if cfg.time_stamps == "regular":
        timed = [dataclasses.replace(w, t=regular_times(w.t)) for w in walks]
    else:
        timed = walks
    batch = to_batch(timed, stance=weights, dtype=dtype, device=device)
    gravity = torch.tensor([w.gravity(cfg.gravity) for w in walks], dtype=dtype, device=device)
    gaps = [unobserved_gaps(w.t, stance_mask(s)) for w, s in zip(walks, weights, strict=True)]
    for w, g in zip(walks, gaps, strict=True):
        warn_gaps(w.name, g)
    out = smooth_batch(batch, batch.stance, cfg, gravity=gravity, callback=callback)
    return [dataclasses.replace(_walk_result(out, i, w, weights[i]), unobserved_gaps=gaps[i])
            for i, w in enumerate(walks)]  # fmt: skip
