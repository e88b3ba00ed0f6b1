"""Fine-tune the stance network on the trajectory: through a differentiable EKF, against VICON.

``python -m training trajectory --init runs/tcn/checkpoints/final.ckpt --out runs/traj``

The detector's stance probability ``p`` weights the zero-velocity pseudo-measurements of the
ZUPT-aided EKF (:mod:`pdr.ekf.differentiable`: noise covariance ``R / p``), and the loss is the
position error of the filtered crop against the VICON reference after a closed-form SE(2)
Procrustes fit (a rotation about z and a 3-D translation, differentiable), plus the label BCE of
the label training as an auxiliary term::

    loss = mean over crops of log(RMSE_3D + 1 cm) + aux · BCE(logits, labels; label weights)

Crops are ``crop_s`` seconds of a training walk starting at a labelled stance sample; the
filter starts there from the state of the EKF run with the walk's labels (velocity, attitude,
biases and their covariance), so each crop measures what the stance of its own few strides does
to the trajectory (truncated windows, as AI-IMU dead reckoning trains its covariances). The
network sees the whole walk's causal features (augmented with the bias, scale and noise of the
label training), so its output on a crop is exactly what it gives on the whole walk. Walks at
another rate than the network's are resampled to it first (:func:`pdr.data.resample.resample`).

Honest splits: the 8 validation walks of :data:`training.data.VAL_POSITIONS` are not read.
Of the 30 training walks, :data:`pdr.detect.scores.PYSHOE_INNER_VALIDATION` (6) are the inner
validation split: every ``eval_every`` steps the whole-walk EKF (:func:`pdr.ekf.run_ekf`, soft
weights) runs on them and the checkpoint with the lowest median 2-D ARMSE
(:func:`pdr.metrics.armse_2d`) is kept (the warm start counts as step 0). ``log.csv`` has one
row per step: loss terms, gradient norm, and whether the step was skipped (a non-finite loss or
gradient: nothing is applied then).

With ``--estimator smoother`` the estimator is the MAP smoother on whole walks instead
(:func:`pdr.smooth.api` with ``configs/smoother/real-single-imu.yaml``: soft stance weights, no
robust loss): each step smooths ``walks_per_step`` training walks, warm-started from their last
optimum, and the loss's gradient reaches the weights through the implicit function theorem
(:func:`pdr.smooth.implicit.stance_weight_gradient`: one more linearization and block-tridiagonal
solve, memory independent of the LM iterations); model selection by the soft smoother's median
ARMSE on the inner validation walks.

Writes ``<out>/best.ckpt`` (the warm start's Lightning checkpoint with the fine-tuned weights:
``python -m training export --ckpt <out>/best.ckpt …`` exports it), ``log.csv``, ``eval.csv``.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from pdr.data.atomic import atomic_path, refuse_overwriting
from pdr.data.io import read_walk
from pdr.data.resample import resample
from pdr.data.walk import Walk, to_batch
from pdr.detect.features import compute_features, normalize
from pdr.detect.onnx_detector import RATE_TOLERANCE
from pdr.detect.scores import PYSHOE_INNER_VALIDATION
from pdr.ekf import EkfConfig, combine_sensors, run_ekf
from pdr.ekf.differentiable import initial_covariance, soft_ekf
from pdr.errors import PdrError
from pdr.geometry import quat_to_matrix
from pdr.metrics import armse_2d
from training.data import default_data_dir, labelled, split_walk_dirs
from training.export import load_checkpoint

WARMUP = 200
"""Samples of features before a crop fed to the network (> its receptive field, 127)."""
EPS_RMSE = 0.01
"""m: the floor inside the logarithm of the crop loss."""


@dataclass
class TrainingWalk:
    """A training walk's readings, labels, reference and the labelled EKF's state per sample."""

    walk: Walk
    labels: np.ndarray  # (T,) bool
    label_weight: np.ndarray  # (T,) BCE weights
    omega_m: np.ndarray  # (T, 3) rad/s, combined body-frame readings
    f_m: np.ndarray  # (T, 3) m/s²
    x0: np.ndarray  # (T, 12) labelled EKF's (p=0, v_l, b_g, b_a)
    rot0: np.ndarray  # (T, 3, 3) its R_lb
    cov_bias: np.ndarray  # (T, 6, 6) its bias covariance (b_g, b_a blocks)
    starts: np.ndarray  # crop start candidates


def prepare(walk: Walk, crop: int, margin: int, vicon_weight: float) -> TrainingWalk:
    """Precompute a walk's fixed inputs and crop starts (labelled stance, reference present).

    Labels: the ``stance`` column, or without one :func:`training.data.reference_stance`.
    """
    vicon = walk.meta.get("source_best_detector") == "vicon"
    lab = labelled(walk, margin, vicon_weight if vicon else 1.0, vicon_weight)
    labels = lab.stance
    batch = to_batch([walk])
    omega, f = combine_sensors(batch)
    res = run_ekf(batch, torch.from_numpy(labels)[None], gravity=walk.gravity())
    x0 = np.concatenate(
        (np.zeros((walk.n_samples, 3)), res.v_l[0].numpy(), res.b_g[0].numpy(),
         res.b_a[0].numpy()), 1,
    )  # fmt: skip
    cov_b = np.zeros((walk.n_samples, 6, 6))
    cov_b[:, :3, :3], cov_b[:, 3:, 3:] = res.cov_b_g[0].numpy(), res.cov_b_a[0].numpy()
    ok = np.isfinite(walk.ref_p).all(1)
    window_ok = np.convolve(ok, np.ones(crop), "valid") == crop  # ok[s : s + crop] all
    s = np.arange(WARMUP, walk.n_samples - crop)
    starts = s[labels[s] & window_ok[s]]
    return TrainingWalk(
        walk, labels, lab.weight, omega[0], f[0], x0, quat_to_matrix(res.q_lb[0]).numpy(), cov_b,
        starts,
    )  # fmt: skip


def se2_rmse(est: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """3-D RMSE ``(B,)`` (m) after the least-squares rotation about z and translation.

    ``est``, ``ref``: ``(B, N, 3)``. The rotation angle of the centred horizontal points is
    ``atan2(Σ e × r, Σ e · r)`` (closed form, differentiable away from ``Σ = 0``).
    """
    e = est - est.mean(1, keepdim=True)
    r = ref - ref.mean(1, keepdim=True)
    cross = (e[..., 0] * r[..., 1] - e[..., 1] * r[..., 0]).sum(1)
    dot = (e[..., 0] * r[..., 0] + e[..., 1] * r[..., 1]).sum(1)
    ang = torch.atan2(cross, dot)
    c, s = torch.cos(ang)[:, None], torch.sin(ang)[:, None]
    ex = c * e[..., 0] - s * e[..., 1]
    ey = s * e[..., 0] + c * e[..., 1]
    d2 = (ex - r[..., 0]) ** 2 + (ey - r[..., 1]) ** 2 + (e[..., 2] - r[..., 2]) ** 2
    return d2.mean(1).sqrt()


class Trainer:
    """The fine-tuning loop (see the module docstring)."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.ckpt, module, dm = load_checkpoint(args.init)
        self.module = module.train()
        self.net = module.net
        data = self.ckpt[type(dm).__qualname__]
        self.mean, self.std = np.asarray(data["feature_mean"]), np.asarray(data["feature_std"])
        self.window = int(data["feature_window"])
        self.lookahead = module.lookahead
        self.rate = float(data["rate_hz"])
        self.crop = int(round(args.crop_s * self.rate))
        self.cfg = EkfConfig()
        train_dirs, _ = split_walk_dirs(Path(args.data_dir or default_data_dir()))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pyshoe's known timing quirks (meta.json)
            walks = [read_walk(d) for d in train_dirs]
        for i, (d, w) in enumerate(zip(train_dirs, walks, strict=True)):
            if w.ref_p is None:
                raise PdrError(f"{d}: the trajectory training needs reference positions (ref_p)")
            if abs(w.rate / self.rate - 1.0) > RATE_TOLERANCE:  # the network's rate
                walks[i] = resample(w, self.rate)
        names = args.inner_val.split(",") if args.inner_val else PYSHOE_INNER_VALIDATION
        inner = [d.name in names for d in train_dirs]
        if not any(inner) or all(inner):
            raise PdrError(f"the inner validation walks {names} must be some of the training walks")
        self.inner_val = [w for w, i in zip(walks, inner, strict=True) if i]
        self.train = [prepare(w, self.crop, dm.hparams.ignore_margin, dm.hparams.vicon_weight)
                      for w, i in zip(walks, inner, strict=True) if not i]  # fmt: skip
        self.warm: dict = {}
        self.solves: list[tuple[int, bool]] = []
        if args.estimator == "smoother":
            from pdr.config import load_config
            from pdr.resources import config_path
            from pdr.smooth.config import SmootherConfig

            self.smoother_cfg = load_config(
                SmootherConfig, config_path("smoother", "real-single-imu.yaml")
            )
        self.rng = np.random.default_rng(args.seed)
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=args.lr, weight_decay=1e-4)

    def features(self, walk: Walk, augment: bool) -> np.ndarray:
        """Normalized features ``(T, C)`` float32, with the label training's augmentation."""
        gyr, acc = walk.gyr, walk.acc
        if augment:
            a, rng, k = self.args, self.rng, walk.n_sensors
            gyr = (
                gyr * (1 + a.scale * rng.standard_normal((k, 1)))
                + a.gyr_bias * rng.standard_normal((k, 3))
                + a.gyr_noise * rng.standard_normal(gyr.shape)
            )
            acc = (
                acc * (1 + a.scale * rng.standard_normal((k, 1)))
                + a.acc_bias * rng.standard_normal((k, 3))
                + a.acc_noise * rng.standard_normal(acc.shape)
            )
        x = compute_features(gyr, acc, walk.array.r_sb, window=self.window,
                             gravity=walk.gravity())  # fmt: skip
        return normalize(x, self.mean, self.std)

    def logits(self, feats: torch.Tensor) -> torch.Tensor:
        """Logits aligned with the samples of ``feats (B, n, C)``.

        The last ``lookahead`` samples see zero features, as in the ONNX detector.
        """
        pad = feats.new_zeros(feats.shape[0], self.lookahead, feats.shape[2])
        return self.net(torch.cat((feats, pad), 1))[:, self.lookahead :]

    def step(self) -> dict:
        """One optimizer step on ``batch`` random crops; returns the log row."""
        a, n = self.args, self.crop
        counts = np.array([len(w.starts) for w in self.train], dtype=float)
        which = self.rng.choice(len(self.train), size=a.batch, p=counts / counts.sum())
        feats = {i: self.features(self.train[i].walk, augment=True) for i in set(which)}
        xs, crops = [], []
        for i in which:
            w = self.train[i]
            s = int(self.rng.choice(w.starts))
            xs.append(feats[i][s - WARMUP : s + n])
            crops.append((w, s))
        logit = self.logits(torch.from_numpy(np.stack(xs)))[:, WARMUP:]
        p = torch.sigmoid(logit).double()
        if a.straight_through:  # the filter sees the mask at 0.5, the gradient flows to p
            p = (p.detach() >= 0.5).double() + p - p.detach()

        def stack(get):
            return torch.from_numpy(np.stack([get(w, s) for w, s in crops]))

        omega = stack(lambda w, s: w.omega_m[s : s + n])
        f = stack(lambda w, s: w.f_m[s : s + n])
        dt = stack(lambda w, s: np.diff(w.walk.t[s : s + n]))
        x0 = stack(lambda w, s: w.x0[s])
        rot0 = stack(lambda w, s: w.rot0[s])
        cov0 = initial_covariance(self.cfg, a.batch, dtype=torch.float64)
        cov0[:, 9:, 9:] = stack(lambda w, s: w.cov_bias[s])
        ref = stack(lambda w, s: w.walk.ref_p[s : s + n])
        est = soft_ekf(omega, f, dt, p, x0, rot0, cov0, 9.81, self.cfg)
        rmse = se2_rmse(est, ref)
        traj = torch.log(rmse + EPS_RMSE).mean()
        y = stack(lambda w, s: w.labels[s : s + n].astype(np.float32))
        lw = stack(lambda w, s: w.label_weight[s : s + n].astype(np.float32))
        bce = F.binary_cross_entropy_with_logits(
            logit, y, weight=lw, pos_weight=self.module.pos_weight, reduction="sum"
        ) / lw.sum().clamp_min(1.0)
        loss = traj + a.aux * bce
        self.opt.zero_grad()
        loss.backward()
        grad = torch.nn.utils.clip_grad_norm_(self.net.parameters(), a.clip)
        skipped = not bool(torch.isfinite(loss.detach()) and torch.isfinite(grad))
        if not skipped:
            self.opt.step()
        loss, traj, bce = float(loss.detach()), float(traj.detach()), float(bce.detach())
        return {"loss": loss, "traj": traj, "bce": bce,
                "median_crop_rmse_m": float(rmse.detach().median()), "grad_norm": float(grad),
                "skipped": int(skipped)}  # fmt: skip

    def evaluate(self) -> dict:
        """Median 2-D ARMSE (m) of the whole-walk EKF on the inner validation walks."""
        self.net.eval()
        soft, hard = [], []
        with torch.no_grad():
            for w in self.inner_val:
                x = torch.from_numpy(self.features(w, augment=False))[None]
                p = torch.sigmoid(self.logits(x))[0].double()
                batch = to_batch([w])
                for out, flag in ((soft, True), (hard, False)):
                    res = run_ekf(batch, p[None], gravity=w.gravity(), soft=flag)
                    out.append(armse_2d(res.p_l[0].numpy(), w.ref_p))
        self.net.train()
        return {"soft_median_m": float(np.median(soft)), "hard_median_m": float(np.median(hard)),
                "soft": soft, "hard": hard}  # fmt: skip

    def _smoothed(self, key: tuple[str, int], walk: Walk, p: np.ndarray):
        """``(problem, weights, state)``: the soft-stance smoother's optimum for ``p (T,)``.

        Warm-started from the walk's last optimum; the first start (and the orientation prior's
        reference) is the EKF's with the mask ``stance_mask(p)``, then held. Each solve's
        iterations and whether it converged are appended to ``solves`` (an optimum not
        converged to makes the implicit gradient approximate: the log counts them).
        """
        from pdr.detect import stance_mask
        from pdr.smooth.api import align_gauge, initial_state
        from pdr.smooth.problem import build_problem
        from pdr.smooth.solver import levenberg_marquardt

        batch = to_batch([walk], stance=[p], dtype=torch.float64)
        weights = batch.stance.to(batch.t) * batch.mask
        gravity = torch.tensor([walk.gravity()], dtype=torch.float64)
        if key not in self.warm:
            x0 = initial_state(batch, stance_mask(weights), gravity)
            self.warm[key] = (x0, align_gauge(x0).q_lb[:, 0])
        x0, q_ref = self.warm[key]
        problem = build_problem(batch, weights, gravity, q_ref, self.smoother_cfg)
        res = levenberg_marquardt(problem, x0, self.smoother_cfg.solver)
        self.warm[key] = (res.state, q_ref)
        self.solves.append((res.iterations[0], res.status[0].name == "CONVERGED"))
        return problem, weights, res.state

    def step_smoother(self) -> dict:
        """One optimizer step on ``walks_per_step`` whole training walks through the smoother."""
        from pdr.smooth.implicit import stance_weight_gradient

        a = self.args
        which = self.rng.choice(len(self.train), size=min(a.walks_per_step, len(self.train)),
                                replace=False)  # fmt: skip
        self.opt.zero_grad()
        self.solves = []
        traj_sum, bce_sum, rmses = 0.0, 0.0, []
        for i in which:
            tw = self.train[i]
            logit = self.logits(torch.from_numpy(self.features(tw.walk, augment=True))[None])[0]
            p = torch.sigmoid(logit).double()
            problem, weights, state = self._smoothed(("train", int(i)), tw.walk,
                                                     p.detach().numpy())  # fmt: skip
            ok = torch.from_numpy(np.isfinite(tw.walk.ref_p).all(1))
            pos = state.p_l.detach().clone().requires_grad_(True)
            ref = torch.from_numpy(tw.walk.ref_p[ok.numpy()])[None]
            rmse = se2_rmse(pos[:, ok], ref)
            traj = torch.log(rmse + EPS_RMSE).sum()
            traj.backward()
            dl_dw = stance_weight_gradient(problem, state, weights, pos.grad)[0]
            y = torch.from_numpy(tw.labels.astype(np.float32))
            lw = torch.from_numpy(tw.label_weight.astype(np.float32))
            bce = F.binary_cross_entropy_with_logits(
                logit, y, weight=lw, pos_weight=self.module.pos_weight, reduction="sum"
            ) / lw.sum().clamp_min(1.0)
            ((p * dl_dw).sum() + a.aux * bce).div(len(which)).backward()
            traj_sum += float(traj.detach())
            bce_sum += float(bce.detach())
            rmses.append(float(rmse.detach()))
        grad = torch.nn.utils.clip_grad_norm_(self.net.parameters(), a.clip)
        skipped = not (math.isfinite(traj_sum) and bool(torch.isfinite(grad)))
        if not skipped:
            self.opt.step()
        traj, bce = traj_sum / len(which), bce_sum / len(which)
        return {"loss": traj + a.aux * bce, "traj": traj, "bce": bce,
                "median_crop_rmse_m": float(np.median(rmses)), "grad_norm": float(grad),
                "skipped": int(skipped), "lm_iterations": sum(n for n, _ in self.solves),
                "unconverged": sum(not c for _, c in self.solves)}  # fmt: skip

    def evaluate_smoother(self) -> dict:
        """Median 2-D ARMSE (m) of the soft-stance smoother on the inner validation walks."""
        self.net.eval()
        soft = []
        with torch.no_grad():
            for j, w in enumerate(self.inner_val):
                x = torch.from_numpy(self.features(w, augment=False))[None]
                p = torch.sigmoid(self.logits(x))[0].double().numpy()
                state = self._smoothed(("inner", j), w, p)[2]
                soft.append(armse_2d(state.p_l[0].numpy(), w.ref_p))
        self.net.train()
        return {"soft_median_m": float(np.median(soft)), "hard_median_m": math.nan,
                "soft": soft, "hard": []}  # fmt: skip

    def save(self, path: Path) -> None:
        """The warm start's checkpoint with the current weights."""
        ckpt = dict(self.ckpt)
        ckpt["state_dict"] = {f"net.{k}": v.detach().clone()
                              for k, v in self.net.state_dict().items()}  # fmt: skip
        ckpt["state_dict"]["pos_weight"] = self.module.pos_weight.detach().clone()
        ckpt["trajectory_training"] = {k: v for k, v in vars(self.args).items()}
        with atomic_path(path) as tmp:
            torch.save(ckpt, tmp)


def main(argv: list[str] | None = None) -> int:
    """Run the fine-tuning (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="python -m training trajectory",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--init", required=True, help="label-trained checkpoint (warm start)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--data-dir", default=None, help="pyshoe_vicon folder")
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--batch", type=int, default=128, help="crops per step")
    parser.add_argument("--crop-s", type=float, default=4.0, help="crop length, s")
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--aux", type=float, default=0.2, help="weight of the label BCE")
    parser.add_argument("--clip", type=float, default=1.0, help="gradient-norm clip")
    parser.add_argument(
        "--straight-through", action="store_true",
        help="the filter gets the 0/1 mask at p >= 0.5 (its gradient taken as p's); model "
        "selection by the masked EKF",
    )  # fmt: skip
    parser.add_argument(
        "--estimator", choices=("ekf", "smoother"), default="ekf",
        help="ekf: crops through the differentiable EKF; smoother: whole walks through the MAP "
        "smoother (implicit gradient)",
    )  # fmt: skip
    parser.add_argument("--walks-per-step", type=int, default=6,
                        help="whole walks per step (--estimator smoother)")  # fmt: skip
    parser.add_argument("--eval-every", type=int, default=5)
    parser.add_argument(
        "--inner-val", default=None, metavar="NAMES",
        help="comma-separated training walks for model selection (default: "
        "pdr.detect.scores.PYSHOE_INNER_VALIDATION)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    aug = "augmentation of the network's input, per walk and step: σ of the"
    parser.add_argument("--gyr-bias", type=float, default=0.02, help=f"{aug} gyro bias, rad/s")
    parser.add_argument("--acc-bias", type=float, default=0.2, help=f"{aug} acc. bias, m/s²")
    parser.add_argument("--gyr-noise", type=float, default=0.005, help=f"{aug} gyro noise, rad/s")
    parser.add_argument("--acc-noise", type=float, default=0.05, help=f"{aug} acc. noise, m/s²")
    parser.add_argument("--scale", type=float, default=0.01, help=f"{aug} scale factor (relative)")
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    try:
        refuse_overwriting([out / n for n in ("best.ckpt", "log.csv", "eval.csv")], [args.init])
        out.mkdir(parents=True, exist_ok=True)
        trainer = Trainer(args)
    except PdrError as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    log_f = (out / "log.csv").open("w", newline="")
    eval_f = (out / "eval.csv").open("w", newline="")
    log, ev = None, csv.writer(eval_f)
    ev.writerow(["step", "time_s", "soft_median_m", "hard_median_m", "soft", "hard"])
    best = math.inf
    smoother = args.estimator == "smoother"
    evaluate = trainer.evaluate_smoother if smoother else trainer.evaluate
    train_step = trainer.step_smoother if smoother else trainer.step
    for step in range(args.steps + 1):
        if step % args.eval_every == 0 or step == args.steps:
            r = evaluate()
            ev.writerow([step, round(time.perf_counter() - start, 1), r["soft_median_m"],
                         r["hard_median_m"], " ".join(f"{x:.4f}" for x in r["soft"]),
                         " ".join(f"{x:.4f}" for x in r["hard"])])  # fmt: skip
            eval_f.flush()
            print(f"step {step}: inner-val {args.estimator} median soft "
                  f"{r['soft_median_m']:.4f} m, hard {r['hard_median_m']:.4f} m",
                  flush=True)  # fmt: skip
            score = r["hard_median_m" if args.straight_through else "soft_median_m"]
            if score < best:
                best = score
                trainer.save(out / "best.ckpt")
        if step == args.steps:
            break
        row = {"step": step + 1, **train_step(), "time_s": round(time.perf_counter() - start, 1)}
        if log is None:
            log = csv.DictWriter(log_f, fieldnames=list(row))
            log.writeheader()
        log.writerow(row)
        log_f.flush()
        if row["skipped"]:
            print(f"step {step + 1}: non-finite loss or gradient, skipped", flush=True)
    log_f.close()
    eval_f.close()
    kind = "masked" if args.straight_through else "soft"
    print(f"best inner-val median ({kind} {args.estimator}) {best:.4f} m → {out / 'best.ckpt'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
