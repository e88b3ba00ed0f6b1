"""Fixed-lag smoothing: the batch smoother's model over a sliding window, online.

The window holds the nodes (samples) of the last stretch of a walk. New samples enter at its
head; after each update (a few Levenberg-Marquardt iterations over the window), the nodes more
than ``online.lag`` behind the head leave at its tail: their estimates are final, and what they
knew about the first remaining node is kept as a Gaussian prior on it
(:class:`pdr.smooth.problem.NodePrior`: the Schur complement of their Gauss-Newton system,
fixed at the linearization point of the marginalization, i.e. first-estimate Jacobians), so the
information of the whole past stays in the window, including the gauge priors and those on the
biases (the system never becomes indeterminate, however long the standstill).

Cadence: an update at every stance onset (the first stance sample after a swing), or when
``online.max_interval_s`` of data came in since the last one. Start-up: nothing is estimated
until the first stance run of :data:`START_STANCE_S`; the first window starts from the batch
smoother's strapdown start (:func:`pdr.smooth.api.initial_state`) on the samples so far, i.e.
causally. Later samples enter from the strapdown integration of their readings from the window's
newest node (:func:`_extend`).

Each sample's estimate comes out twice (:class:`pdr.stream.estimator.OnlineUpdate`): ``head``
at the update that first includes it (latency: up to one update interval behind the input, plus
the compute time), and ``final`` when it leaves the window; both with the marginal standard
deviations of the window's system at that update. At the end of the input the last window is
solved to convergence (``solver.max_iterations``), so a lag that keeps the whole walk in the
window gives the batch smoother's estimate.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from pdr.data.trajectory import Trajectory, concatenate
from pdr.data.walk import ArrayGeometry, Walk, to_batch
from pdr.detect.postprocess import runs
from pdr.detect.registry import stance_mask
from pdr.ekf.filter import combine_sensors
from pdr.errors import PdrError
from pdr.geometry.quaternion import quat_mul, quat_normalize, quat_rotate, so3_exp
from pdr.smooth.api import (
    initial_state,
    torch_threads,
    trajectory_rows,
    unobserved_gaps,
    warn_gaps,
)
from pdr.smooth.blocktri import blocktri_factor_solve
from pdr.smooth.config import SmootherConfig
from pdr.smooth.problem import NodePrior, Problem, build_problem
from pdr.smooth.solver import Status, levenberg_marquardt
from pdr.smooth.start import angular_acceleration, quat_prefix_product, stance_drift
from pdr.smooth.state import BODY_VARIABLES, SENSOR_VARIABLES, SmootherState
from pdr.smooth.uncertainty import marginals, system_factor
from pdr.stream.estimator import OnlineSummary, OnlineUpdate

Tensor = torch.Tensor

#: s: the first update waits for a stance run this long (the initial tilt comes from gravity).
START_STANCE_S = 0.1
_NAMES = BODY_VARIABLES + SENSOR_VARIABLES


def _nodes(state: SmootherState, index: slice) -> SmootherState:
    return SmootherState(**{n: state.variable(n)[:, index] for n in _NAMES})


def _cat(a: SmootherState, b: SmootherState) -> SmootherState:
    return SmootherState(**{n: torch.cat((a.variable(n), b.variable(n)), 1) for n in _NAMES})


def _onsets(stance: np.ndarray) -> np.ndarray:
    """Indices k ≥ 1 where a stance run starts (stance[k] and not stance[k - 1])."""
    starts = runs(stance)[0]
    return starts[starts > 0]


class FixedLagSmoother:
    """The fixed-lag smoother of one walk (module docstring), an online estimator.

    Implements :class:`pdr.stream.estimator.OnlineEstimator`: :meth:`push` chunks of samples in
    time order with their stance, :meth:`finish` at the end; CPU, one walk, on
    ``solver.num_threads`` torch threads (as the batch smoother).

    Args:
        array: the array geometry (K sensors).
        gravity: m/s², local gravity magnitude.
        config: the model and ``online`` settings; None = defaults. ``time_stamps: regular`` fits
            a clock to the whole walk and is refused (not causal).
        dtype: of the state (float64 default; the system is float64 either way).
    """

    def __init__(
        self,
        array: ArrayGeometry,
        gravity: float,
        config: SmootherConfig | None = None,
        dtype: torch.dtype = torch.float64,
    ):
        self.cfg = config or SmootherConfig()
        if self.cfg.time_stamps != "actual":
            raise PdrError(
                "time_stamps: regular fits a clock to the whole walk and is not causal: use "
                "time_stamps: actual for fixed-lag smoothing"
            )
        self.opt = self.cfg.online
        self.array, self.dtype = array, dtype
        self.gravity = torch.tensor([gravity], dtype=dtype)
        k = array.n_sensors
        # samples not yet final: the window's nodes [0, n_window), then the pending ones
        self._t = np.empty(0)
        self._gyr, self._acc = np.empty((0, k, 3)), np.empty((0, k, 3))
        self._stance = np.empty(0)
        self._n_window = 0
        self.state: SmootherState | None = None  # of the window's nodes
        self.prior: NodePrior | None = None
        self.q_ref: Tensor | None = None  # roll/pitch reference of the walk's first node
        counts = (
            "iterations",
            "max_iterations_updates",
            "failed_updates",
            "final_samples",
            "deferred_marginalizations",
        )
        self._summary = OnlineSummary(details={**dict.fromkeys(counts, 0), "unobserved_gaps": []})
        self._last_t = -np.inf
        self._measured = np.zeros(k, dtype=bool)  # sensors with a reading so far

    # ---- the estimator interface --------------------------------------------------------------

    def push(
        self, t: np.ndarray, gyr: np.ndarray, acc: np.ndarray, stance: np.ndarray
    ) -> OnlineUpdate:
        """Add samples (see :class:`pdr.stream.estimator.OnlineEstimator`); run due updates."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        k = self.array.n_sensors
        gyr = np.asarray(gyr, dtype=np.float64).reshape(len(t), k, 3)
        acc = np.asarray(acc, dtype=np.float64).reshape(len(t), k, 3)
        stance = np.asarray(stance, dtype=np.float64).reshape(len(t))
        if len(t) and not (t[0] > self._last_t and np.all(np.diff(t) > 0)):
            raise PdrError("sample times must be strictly increasing, also across chunks")
        if len(t):
            self._last_t = float(t[-1])
        self._t = np.concatenate((self._t, t))
        self._gyr = np.concatenate((self._gyr, gyr))
        self._acc = np.concatenate((self._acc, acc))
        weight = np.clip(np.nan_to_num(stance), 0.0, 1.0)
        if not self.cfg.stance.learned_soft:
            weight = stance_mask(weight).astype(np.float64)
        self._stance = np.concatenate((self._stance, weight))
        self._measured |= (np.isfinite(gyr).all(-1) | np.isfinite(acc).all(-1)).any(0)
        if len(self._t) > len(t):  # the gap from the previous chunk too
            t, weight = self._t[-len(t) - 1 :], self._stance[-len(t) - 1 :]
        gaps = unobserved_gaps(t, weight > 0.5)
        self._summary.details["unobserved_gaps"] += gaps
        warn_gaps("stream", gaps, 'report.json "estimator", "unobserved_gaps"')
        out = OnlineUpdate()
        with torch_threads(self.cfg.solver.num_threads):
            while (count := self._due()) is not None:
                _merge(out, self._update(count, final=False))
        return out

    def finish(self) -> OnlineUpdate:
        """Solve the last window to convergence; every remaining sample comes out final."""
        pending = len(self._t) - self._n_window
        if self.state is None:
            if len(self._t) == 0:
                return OnlineUpdate()
            raise PdrError(
                f"no stance run of {START_STANCE_S:g} s in {len(self._t)} samples: the fixed-lag "
                "smoother starts at the first stance phase (check the detector or its threshold)"
            )
        with torch_threads(self.cfg.solver.num_threads):
            return self._update(pending, final=True)

    def summary(self) -> OnlineSummary:
        """Status and counts so far (``iterations``, updates that hit their bound, ...)."""
        return self._summary

    # ---- updates ------------------------------------------------------------------------------

    def _due(self) -> int | None:
        """How many pending samples the next update takes, or None while none is due."""
        n, first = len(self._t), self._n_window
        if n == first:
            return None
        mask = self._stance > 0.5
        if self.state is None:  # start at the end of the first stance run of START_STANCE_S
            for a, b in zip(*runs(mask), strict=True):
                if self._t[b - 1] - self._t[a] >= START_STANCE_S - 1e-9:
                    return b - first if b < n else None
            return None
        onsets = _onsets(mask)
        onsets = onsets[onsets >= first] - first
        over = np.flatnonzero(self._t[first:] - self._t[first - 1] >= self.opt.max_interval_s)
        ends = np.concatenate((onsets[:1], over[:1]))
        return int(ends.min()) + 1 if len(ends) else None

    def _window_walk(self, stop: int) -> Walk:
        """Samples ``[0, stop)`` of the buffer as a walk."""
        return Walk(t=self._t[:stop], gyr=self._gyr[:stop], acc=self._acc[:stop],
                    array=self.array)  # fmt: skip

    def _update(self, count: int, final: bool) -> OnlineUpdate:
        """Take ``count`` pending samples into the window, solve, let the old nodes leave."""
        first, stop = self._n_window, self._n_window + count
        walk = self._window_walk(stop)
        batch = to_batch([walk], stance=[self._stance[:stop]], dtype=self.dtype)
        if self.state is None:
            start = initial_state(batch, batch.stance > 0.5, self.gravity, "strapdown")
            self.q_ref = start.q_lb[:, 0]
            self.state, first = start, 0
        elif count:
            self.state = _cat(self.state, _extend(self.state, batch, first, float(self.gravity)))
        problem = window_problem(batch, self.gravity, self.q_ref, self.cfg, self.prior)
        problem.keep_constant = final
        options = self.cfg.solver
        if not final:
            options = dataclasses.replace(options, max_iterations=self.opt.max_iterations)
        res = levenberg_marquardt(problem, self.state, options, keep_bounded_factor=not final)
        self._count(res.status[0], res.iterations[0], final)
        if not all(torch.isfinite(res.state.variable(n)).all() for n in _NAMES):
            self._summary.status = "failed"
            raise PdrError(f"the fixed-lag update at t = {walk.t[-1]:.6g} s gave a non-finite "
                           "state")  # fmt: skip
        self.state = res.state
        factor = res.last_factor or system_factor(res.linearization, "seq")
        std = marginals(factor, res.state)
        del factor
        self._n_window = stop
        head = self._rows(std, slice(first, stop))
        cut = stop if final else self._cut()
        out = OnlineUpdate(head=head, final=self._rows(std, slice(0, cut)) if cut else None)
        if cut and not final:
            try:
                self.prior = self._marginalize(cut)
            except MarginalizationError:
                self._defer()
                cut, out.final = 0, None
        self._drop(cut)
        return out

    def _defer(self) -> None:
        """Keep the nodes whose marginalization failed in the window until a later update."""
        self._summary.details["deferred_marginalizations"] += 1
        span = float(self._t[self._n_window - 1] - self._t[0])
        if span > 2.0 * self.opt.max_lag_s + self.opt.max_interval_s:
            self._summary.status = "failed"
            raise PdrError(f"the window reached {span:.3g} s: the system of its tail stayed "
                           "not positive definite (extreme noise densities?)")  # fmt: skip

    def _count(self, status: Status, iterations: int, final: bool) -> None:
        """Count an update; the status: failed if any update failed, else the last one's."""
        s = self._summary
        s.updates += 1
        s.details["iterations"] += iterations
        if status == Status.MAX_ITERATIONS:
            s.details["max_iterations_updates"] += 1
        if status == Status.FAILED:
            s.details["failed_updates"] += 1
            s.status = "failed"
        elif final and s.status != "failed":
            s.status = "converged" if status == Status.CONVERGED else "max_iterations"

    def _cut(self) -> int:
        """Number of window nodes that leave after this update (at least one node stays).

        Those before the lag's time, the tail then moved back to the latest stance sample at
        or before it, if any: a resting foot's state is well determined (zero velocity and
        angular rate), a swinging one's can lose its weakest directions (heading) to round-off
        in the Schur complement under the strong position dynamics of real-walk configs.
        """
        t, n = self._t[: self._n_window], self._n_window
        head = t[-1]
        if self.opt.lag_unit == "seconds":
            cut_time = head - self.opt.lag
        else:
            onsets = _onsets(self._stance[:n] > 0.5)
            marks = np.concatenate(([head], t[onsets[onsets < n - 1]][::-1]))
            whole, frac = int(np.floor(self.opt.lag)), self.opt.lag % 1.0
            if whole + (frac > 0) < len(marks):
                a = marks[whole]
                cut_time = a - frac * (a - marks[whole + 1]) if frac > 0 else a
            else:
                cut_time = -np.inf
        cut_time = max(cut_time, head - self.opt.max_lag_s)
        cut = int(min(np.searchsorted(t, cut_time, side="left"), n - 1))
        resting = np.flatnonzero(self._stance[1 : cut + 1] > 0.5)
        return int(resting[-1]) + 1 if len(resting) else cut

    def _marginalize(self, cut: int) -> NodePrior:
        """The prior on window node ``cut`` from nodes ``[0, cut)`` (:func:`marginal_prior`)."""
        sub = to_batch([self._window_walk(cut + 1)], stance=[self._stance[: cut + 1]],
                       dtype=self.dtype)  # fmt: skip
        problem = window_problem(sub, self.gravity, self.q_ref, self.cfg, self.prior)
        problem.keep_constant = False
        return marginal_prior(problem, _nodes(self.state, slice(0, cut + 1)))

    def _drop(self, cut: int) -> None:
        """Forget the first ``cut`` buffered samples (they left the window)."""
        if not cut:
            return
        self._t, self._gyr, self._acc = self._t[cut:], self._gyr[cut:], self._acc[cut:]
        self._stance = self._stance[cut:]
        self._n_window -= cut
        self.state = _nodes(self.state, slice(cut, None)) if self._n_window else None
        self._summary.details["final_samples"] += cut

    def _rows(self, std, rows: slice) -> Trajectory | None:
        if rows.stop <= rows.start:
            return None
        silent = np.flatnonzero(~self._measured).tolist()  # no reading yet: biases are NaN
        return trajectory_rows(self.state, std, 0, rows, self._t[rows], self._stance[rows],
                               silent)  # fmt: skip


class MarginalizationError(PdrError):
    """The Gauss-Newton system of the nodes to marginalize is not positive definite."""


def window_problem(
    batch, gravity: Tensor, q_ref: Tensor, config: SmootherConfig, prior: NodePrior | None
) -> Problem:
    """The problem of a window (one walk): its factors, with ``prior`` on its first node.

    The prior holds what the nodes that left knew, including the first node's own
    measurements (gyroscope, accelerometer, stance), so those rows are left out here; without a
    prior (the walk's first window) the gauge priors of the config stand in its place.
    """
    problem = build_problem(batch, batch.stance, gravity, q_ref, config, prior)
    return problem if prior is None else _without_node_rows(problem, 0)


def marginal_prior(problem: Problem, state: SmootherState) -> NodePrior:
    """What the factors of ``problem`` (one walk, nodes 0…c) say about its last node c.

    Node c's own rows are kept (c becomes the next window's first node, whose own rows that
    window leaves out: :func:`window_problem`), so the prior is well conditioned: without them
    node c's acceleration and angular acceleration would be held by their weak random walks
    only (a condition number beyond float64's 1/ε on real walks). At ``state`` (the
    linearization point, fixed from then on) the sequential Cholesky factor of the problem's
    Gauss-Newton system ends in the factor ``R`` of the Schur complement onto node c, and the
    reduced gradient is ``RᵀR (H⁻¹ g)[c]``, so ``e = R (H⁻¹ g)[c]``.

    Raises:
        MarginalizationError: the system is not (numerically) positive definite.
    """
    lin = problem.linearize(state)
    factor, x = blocktri_factor_solve(lin.diag, lin.sub, lin.grad, "seq", overwrite=True)
    if not bool(factor.ok[0]):
        raise MarginalizationError("the system of the nodes leaving the window is not "
                                   "positive definite")  # fmt: skip
    x = x[0, -1]
    r = factor.r[0, -1].clone()
    last = problem.nodes - 1
    return NodePrior(mean=_nodes(state, slice(last, last + 1)), r=r, e=r @ x)


def _merge(out: OnlineUpdate, more: OnlineUpdate) -> None:
    """Append ``more``'s rows to ``out``'s."""
    for name in ("head", "final"):
        a, b = getattr(out, name), getattr(more, name)
        setattr(out, name, b if a is None else a if b is None else concatenate([a, b]))


def _without_node_rows(problem: Problem, node: int) -> Problem:
    """``problem`` (one walk) without the rows of its per-node factors at ``node``."""
    factors = []
    for f in problem.factors:
        if f.span == "node":
            s = problem.n_sensors if f.per_sensor else 1
            weight = f.weight.clone()
            weight[node * s : (node + 1) * s] = 0.0
            f = dataclasses.replace(f, weight=weight)
        factors.append(f)
    return Problem(factors, problem.mask, problem.n_sensors, problem.robust, problem.chunk,
                   problem.prior, keep_constant=problem.keep_constant)  # fmt: skip


def _extend(state: SmootherState, batch, first: int, gravity: float) -> SmootherState:
    """Nodes ``first, …`` of ``batch`` by strapdown integration from the state's last node.

    The sensors' readings combined in B (:func:`pdr.ekf.filter.combine_sensors`, lever arms
    removed), less the last node's biases mapped into B; orientation by the gyro; velocity by
    the smoother's discrete dynamics, then de-drifted to zero at the new stance samples as the
    batch start does (:func:`pdr.smooth.start.stance_drift`, anchored at the last node's
    estimate), position from it; α_B by differences; the biases held. Without the de-drift a
    long swing's drift would make the next stance's zero-velocity residuals outliers to a
    robust loss, which would then overrule them.
    """
    omega_m, f_m = (torch.from_numpy(a[0, first - 1 :]).to(state.p_l) for a in
                    combine_sensors(batch))  # fmt: skip
    t = batch.t[0, first - 1 :].to(state.p_l)
    last = _nodes(state, slice(-1, None))
    r_sb = batch.r_sb.to(state.p_l)
    b_g = torch.einsum("kji,kj->i", r_sb, last.b_g[0, 0]) / r_sb.shape[0]
    b_a = torch.einsum("kji,kj->i", r_sb, last.b_a[0, 0]) / r_sb.shape[0]
    omega = omega_m - b_g
    omega[0] = last.omega_b[0, 0]
    dt = (t[1:] - t[:-1])[:, None]
    dq = so3_exp(omega[:-1] * dt)
    q = quat_normalize(quat_mul(last.q_lb[0].expand_as(dq), quat_prefix_product(dq)))
    g_l = torch.zeros(3, dtype=t.dtype)
    g_l[2] = -gravity
    a_l = torch.cat((last.a_l[0], quat_rotate(q, f_m[1:] - b_a) + g_l))
    v = torch.cat((last.v_l[0], last.v_l[0, 0] + torch.cumsum(dt * a_l[:-1], 0)))
    anchors = batch.stance[0, first - 1 :] > 0.5
    anchors[0] = True
    error = torch.cat((torch.zeros_like(v[:1]), v[1:]))  # the drift is 0 at the last node
    drift = torch.where(anchors[:, None], error, v)
    drift = stance_drift(t[None], drift[None], anchors[None])[0]
    v = v - drift
    a_l[:-1] -= (drift[1:] - drift[:-1]) / dt
    p = last.p_l[0, 0] + torch.cumsum(dt * (v[:-1] + 0.5 * dt * a_l[:-1]), 0)
    alpha = angular_acceleration(omega[None], t[None], torch.ones_like(t[None], dtype=torch.bool))
    m = len(q)
    return SmootherState(
        p_l=p[None], v_l=v[None, 1:], a_l=a_l[None, 1:], q_lb=q[None], omega_b=omega[None, 1:],
        alpha_b=alpha[:, 1:], b_g=last.b_g.expand(1, m, -1, -1).clone(),
        b_a=last.b_a.expand(1, m, -1, -1).clone(),
    )  # fmt: skip
