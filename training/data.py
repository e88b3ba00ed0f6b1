"""Labelled walks for the stance network: real pyshoe VICON walks (+ simulated walks).

Label noise. The ``stance`` column of the pyshoe walks is the output of the classical detector
that did best on that trial (threshold grid-searched against VICON); in about a quarter of them
it is the ``vicon`` detector, derived from the reference's own velocity, whose edges disagree
most with the IMU (it agrees with SHOE on only ~0.9 of the samples there). So:

- a margin of ``ignore_margin`` samples each side of every labelled transition gets loss weight
  0 (the detectors' edges differ by a few samples; the network is not taught one of them);
- walks labelled by ``vicon`` are kept (they are the trials where the IMU detectors failed) but
  weighted ``vicon_weight``.

Validation is the FIXED split of the brief: the walks at positions 0, 5, …, 35 of the sorted
walk directories, never trained on; they are scored against their ``stance`` labels as they are.

Training samples are random crops of the training walks, each drawn from its own seed (see
:class:`SeedSampler`), with augmentation: a per-crop gyro/accelerometer bias, scale factor and
white noise per sensor, and a time stretch (gait speed): the crop is resampled at ``s`` raw
samples per output sample and the gyro scaled by ``s`` (accelerations are not rescaled).
Board rotations are not augmented: the features are rotation-invariant (pdr.detect.features).
Off by default (:class:`Augment`): a lower recording rate (band-limited and resampled back),
standing still for long, and stretches of missing (NaN) readings.

Walks without a ``stance`` column are labelled from their reference positions
(:func:`reference_stance`); walks at another rate are resampled to the model's.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from pdr.data.io import read_walk
from pdr.data.walk import Walk
from pdr.detect.features import (
    compute_features,
    feature_context,
    normalization_stats,
    normalize,
)
from pdr.detect.onnx_detector import RATE_TOLERANCE
from pdr.detect.scores import CROSSVAL_FOLDS, PYSHOE_VALIDATION, PYSHOE_WALKS, crossval_fold
from pdr.resources import shared_data_root

VAL_POSITIONS: tuple[int, ...] = tuple(PYSHOE_WALKS.index(n) for n in PYSHOE_VALIDATION)
"""Positions in the sorted pyshoe_vicon walk list of :data:`pdr.detect.scores.PYSHOE_VALIDATION`."""


def default_data_dir() -> Path:
    """``$PDR_SHARED_DATA/pyshoe_vicon``, else ``shared/data/pyshoe_vicon`` beside the repo."""
    return shared_data_root() / "pyshoe_vicon"


def split_walk_dirs(data_dir: Path, val_positions=VAL_POSITIONS) -> tuple[list[Path], list[Path]]:
    """(training, validation) walk folders of ``data_dir``, by position in the sorted list."""
    dirs = sorted(p for p in Path(data_dir).iterdir() if p.is_dir())
    val = set(val_positions)
    train = [d for i, d in enumerate(dirs) if i not in val]
    return train, [d for i, d in enumerate(dirs) if i in val]


@dataclass
class LabelledWalk:
    """One walk's readings, labels and per-sample loss weights.

    Attributes:
        name: walk name.
        t: ``(T,)`` s.
        gyr: ``(T, K, 3)`` rad/s in S_i.  acc: ``(T, K, 3)`` m/s² in S_i.
        r_sb: ``(K, 3, 3)``.  gravity: m/s².
        stance: ``(T,)`` bool labels.  weight: ``(T,)`` float loss weights.
        group: what the walk stands for in reports (``"pyshoe"``, ``"sim/<preset>/<speed>"``).

    """

    name: str
    t: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    r_sb: np.ndarray
    gravity: float
    stance: np.ndarray
    weight: np.ndarray
    group: str = "pyshoe"


def label_weights(stance: np.ndarray, margin: int, walk_weight: float) -> np.ndarray:
    """``walk_weight`` everywhere but within ``margin`` samples of a label transition (0)."""
    w = np.full(stance.shape, walk_weight, dtype=np.float64)
    edges = np.flatnonzero(np.diff(stance.astype(np.int8)) != 0)
    for e in edges:  # transition between samples e and e + 1
        w[max(e + 1 - margin, 0) : e + 1 + margin] = 0.0
    return w


REFERENCE_SPEED_MPS = 0.1
"""Speed of the reference below which a sample is labelled stance (:func:`reference_stance`)."""


def reference_stance(
    walk: Walk, speed_mps: float = REFERENCE_SPEED_MPS, window_s: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """Stance labels from the reference positions: ``(stance (T,) bool, known (T,) bool)``.

    A sample is stance where the reference moved less than ``speed_mps`` m/s on average over
    the ``window_s`` s centred on it (``|p(t + h) − p(t − h)| / 2h``: the positions' noise is
    divided by the window, not amplified as a derivative would); ``known`` is False where a
    sample of the window is untracked (NaN) or outside the walk. For walks with a reference but
    no labels.
    """
    h = max(1, int(round(window_s * walk.rate / 2)))
    n = walk.n_samples
    speed = np.full(n, np.nan)
    if n > 2 * h:
        step = np.linalg.norm(walk.ref_p[2 * h :] - walk.ref_p[: -2 * h], axis=1)
        speed[h : n - h] = step / (walk.t[2 * h :] - walk.t[: -2 * h])
    tracked = np.isfinite(walk.ref_p).all(axis=1)
    known = np.isfinite(speed) & (np.convolve(~tracked, np.ones(2 * h + 1), "same") == 0)
    return known & (np.nan_to_num(speed, nan=np.inf) < speed_mps), known


def labelled(walk: Walk, margin: int, walk_weight: float, ref_weight: float) -> LabelledWalk:
    """Make a :class:`LabelledWalk` of a walk with stance labels, or else with a reference.

    Labels are the ``stance`` column (loss weight ``walk_weight``) or, without one,
    :func:`reference_stance` (loss weight ``ref_weight``; 0 where the reference is missing).
    """
    if walk.stance is not None:
        stance, weight = np.asarray(walk.stance, dtype=bool), walk_weight
        known = np.ones(stance.shape, dtype=bool)
    elif walk.ref_p is not None:
        (stance, known), weight = reference_stance(walk), ref_weight
    else:
        raise ValueError(f"walk {walk.name!r} has neither stance labels nor reference positions")
    return LabelledWalk(
        walk.name, walk.t, walk.gyr, walk.acc, walk.array.r_sb, walk.gravity(), stance,
        label_weights(stance, margin, weight) * known,
    )  # fmt: skip


def read_labelled(path: Path, margin: int, vicon_weight: float, rate_hz: float) -> LabelledWalk:
    """Read a walk for training, at ``rate_hz``.

    A walk whose median rate is more than :data:`pdr.detect.onnx_detector.RATE_TOLERANCE` off is
    resampled. Labels from the ``vicon`` detector or from the reference weigh ``vicon_weight``,
    others 1. Sampling warnings (pyshoe's jittery time stamps, meta.json) are silenced.
    """
    from pdr.data.resample import resample

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        walk = read_walk(path)
        if abs(walk.rate / rate_hz - 1.0) > RATE_TOLERANCE:
            walk = resample(walk, rate_hz)
    vicon = walk.meta.get("source_best_detector") == "vicon"
    return labelled(walk, margin, vicon_weight if vicon else 1.0, vicon_weight)


@dataclass(frozen=True)
class Augment:
    """Per-crop augmentation magnitudes (standard deviations; 0 switches one off).

    Attributes:
        gyr_bias: rad/s.  acc_bias: m/s².  gyr_noise: rad/s.  acc_noise: m/s².
        scale: relative scale-factor error.  stretch: (min, max) time-stretch factor.
        rate_prob: share of crops band-limited to a recording rate drawn from ``rates`` (Hz)
            (:func:`band_limit`).
        stand_prob: share of crops in which a stance sample is held for ``stand_s`` (min, max)
            s (standing still long; labelled stance).
        missing_prob: share of crops with a stretch of ``missing_s`` (min, max) s of missing
            (NaN) readings, weight 0 there.

    """

    gyr_bias: float = 0.02
    acc_bias: float = 0.2
    gyr_noise: float = 0.005
    acc_noise: float = 0.05
    scale: float = 0.01
    stretch: tuple[float, float] = (0.85, 1.2)
    rate_prob: float = 0.0
    rates: tuple[float, float] = (50.0, 200.0)
    stand_prob: float = 0.0
    stand_s: tuple[float, float] = (2.0, 10.0)
    missing_prob: float = 0.0
    missing_s: tuple[float, float] = (0.05, 1.0)


def band_limit(x: np.ndarray, rate_hz: float, to_hz: float, phase: float) -> np.ndarray:
    """``x (n, ...)`` sampled at ``rate_hz`` as if recorded at ``to_hz`` and resampled back.

    A zero-phase order-4 Butterworth at 0.4·``to_hz`` (the recorder's anti-aliasing), samples
    at ``to_hz`` starting ``phase`` ∈ [0, 1) of its period in, and linear interpolation onto
    the original grid (what the detector's resampling does): the information a walk recorded at
    ``to_hz`` carries, on the model's grid.
    """
    from scipy.signal import butter, sosfiltfilt

    n = len(x)
    if to_hz >= rate_hz or n < 16:
        return x
    sos = butter(4, 0.4 * to_hz, fs=rate_hz, output="sos")
    y = sosfiltfilt(sos, x, axis=0)
    step = rate_hz / to_hz
    u = np.arange(phase * step, n - 1, step)
    flat = y.reshape(n, -1)
    low = np.stack([np.interp(u, np.arange(n), c) for c in flat.T], axis=1)
    back = np.stack([np.interp(np.arange(n), u, c) for c in low.T], axis=1)
    return back.reshape(x.shape)


class CropDataset(Dataset):
    """Random augmented crops; item ``seed`` is the crop drawn with ``default_rng(seed)``.

    Each crop has ``warmup + length`` samples: ``(x (n, C) float32 normalized features,
    y (n,) labels, w (n,) weights)``; the warm-up samples (long enough for the feature window
    and the network's receptive field) have weight 0, so every weighted output sees real context.
    """

    def __init__(
        self, walks: list[LabelledWalk], length: int, warmup: int, window: int,
        mean: np.ndarray, std: np.ndarray, augment: Augment, rate_hz: float = 200.0,
    ):  # fmt: skip
        self.walks, self.length, self.warmup, self.window = walks, length, warmup, window
        self.mean, self.std, self.augment, self.rate_hz = mean, std, augment, rate_hz
        sizes = np.array([len(w.stance) for w in walks], dtype=np.float64)
        self.p_walk = sizes / sizes.sum()

    def _stand_still(self, u: np.ndarray, wk: LabelledWalk, rng) -> np.ndarray:
        """``u`` with a labelled stance sample held for ``stand_s`` s (standing still long)."""
        near = np.rint(np.minimum(u, len(wk.stance) - 1)).astype(int)
        still = np.flatnonzero(wk.stance[near] & (wk.weight[near] > 0))
        if still.size == 0:
            return u
        j = int(rng.choice(still))
        m = int(round(rng.uniform(*self.augment.stand_s) * self.rate_hz))
        return np.concatenate([u[:j], np.full(m, u[j]), u[j:]])[: len(u)]

    def __len__(self) -> int:
        return 2**62  # indexed by seed

    def __getitem__(self, seed: int):
        rng = np.random.default_rng(seed)
        wk = self.walks[rng.choice(len(self.walks), p=self.p_walk)]
        a = self.augment
        s = rng.uniform(*a.stretch)
        n = self.warmup + self.length
        t_len = len(wk.stance)
        span = (n - 1) * s
        start = rng.uniform(0.0, max(t_len - 1 - span, 0.0))
        u = start + np.arange(n) * s
        if a.stand_prob and rng.random() < a.stand_prob:
            u = self._stand_still(u, wk, rng)
        inside = u <= t_len - 1
        u = np.minimum(u, t_len - 1)
        i0 = np.floor(u).astype(int)
        i1 = np.minimum(i0 + 1, t_len - 1)
        frac = (u - i0)[:, None, None]
        gyr = (1 - frac) * wk.gyr[i0] + frac * wk.gyr[i1]
        acc = (1 - frac) * wk.acc[i0] + frac * wk.acc[i1]
        near = np.rint(u).astype(int)
        y = wk.stance[near].astype(np.float32)
        w = np.where(inside, wk.weight[near], 0.0)
        w[: self.warmup] = 0.0
        k = gyr.shape[1]
        gyr = s * gyr * (1 + a.scale * rng.standard_normal((k, 3)))
        acc = acc * (1 + a.scale * rng.standard_normal((k, 3)))
        gyr = gyr + a.gyr_bias * rng.standard_normal((k, 3))
        gyr = gyr + a.gyr_noise * rng.standard_normal(gyr.shape)
        acc = acc + a.acc_bias * rng.standard_normal((k, 3))
        acc = acc + a.acc_noise * rng.standard_normal(acc.shape)
        if a.rate_prob and rng.random() < a.rate_prob:
            to_hz, phase = rng.uniform(*a.rates), rng.random()
            gyr = band_limit(gyr, self.rate_hz, to_hz, phase)
            acc = band_limit(acc, self.rate_hz, to_hz, phase)
        if a.missing_prob and rng.random() < a.missing_prob:
            m = int(round(rng.uniform(*a.missing_s) * self.rate_hz))
            j = int(rng.integers(self.warmup // 2, n - 1))
            gyr[j : j + m] = acc[j : j + m] = np.nan
            w[j : j + m] = 0.0
        x = normalize(
            compute_features(gyr, acc, wk.r_sb, window=self.window, gravity=wk.gravity),
            self.mean, self.std,
        )  # fmt: skip
        return torch.from_numpy(x), torch.from_numpy(y), torch.from_numpy(w.astype(np.float32))


class WholeWalkDataset(Dataset):
    """Whole walks, unaugmented: ``(x (T, C), y (T,), w (T,), i)`` per item (validation).

    ``i`` is the walk's index, so that scores gathered from DDP ranks (each scores its share of
    the walks; the distributed sampler repeats some to even the shares) are counted once per walk.
    """

    def __init__(self, walks: list[LabelledWalk], window: int, mean: np.ndarray, std: np.ndarray):
        self.items = []
        for wk in walks:
            f = compute_features(wk.gyr, wk.acc, wk.r_sb, window=window, gravity=wk.gravity)
            self.items.append((
                torch.from_numpy(normalize(f, mean, std)),
                torch.from_numpy(wk.stance.astype(np.float32)),
                torch.from_numpy(wk.weight.astype(np.float32)),
            ))  # fmt: skip

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int):
        return (*self.items[i], i)


class SeedSampler(Sampler[int]):
    """Yield ``n`` crop seeds per epoch, drawn from ``(seed, epoch)``.

    Reproducible, new every epoch, and the same on every DDP rank: Lightning wraps the sampler
    in its ``DistributedSamplerWrapper``, which gives each rank a disjoint share of the seeds (so
    ranks train on different crops) and forwards ``set_epoch``.
    """

    def __init__(self, n: int, seed: int):
        self.n, self.seed, self.epoch = n, seed, 0

    def set_epoch(self, epoch: int) -> None:
        """Set the epoch (Lightning calls this at every epoch start)."""
        self.epoch = epoch

    def __iter__(self):
        rng = np.random.default_rng([self.seed, self.epoch])
        return iter(rng.integers(0, 2**62, self.n).tolist())

    def __len__(self) -> int:
        return self.n


@dataclass(frozen=True)
class SimSpec:
    """Simulated walks (``pdr.sim.simulate_preset``) added to the training data.

    Every (preset, speed) pair gets ``walks`` training walks and ``val_walks`` held-out ones
    (other seeds), each simulated at a rate drawn from ``rates`` and resampled to the model's
    rate with :func:`pdr.data.resample.resample` (anti-aliased): rate resampling as augmentation.
    The simulator's bias preset is drawn per walk from ``biases``. Their labels are exact: no
    ignore margin; loss weight ``weight``.

    Attributes:
        walks: training walks per (preset, speed); 0 = no simulated data.
        val_walks: held-out walks per (preset, speed), scored by the export.
        presets: path presets.  speeds: gait speeds.  duration_s: s per walk.
        rates: Hz.  biases: bias presets.  weight: loss weight.  seed: base seed.

    """

    walks: int = 0
    val_walks: int = 1
    presets: tuple[str, ...] = ("random", "stairs")
    speeds: tuple[str, ...] = ("slow", "normal", "fast", "run")
    duration_s: float = 30.0
    rates: tuple[float, ...] = (100.0, 200.0, 400.0)
    biases: tuple[str, ...] = ("paper-like", "calibrated", "none")
    weight: float = 0.5
    seed: int = 1000


def simulated_walks(spec: SimSpec, rate_hz: float, held_out: bool) -> list[LabelledWalk]:
    """Simulate the training (or held-out) walks of ``spec``, at ``rate_hz``."""
    from pdr.data.resample import resample
    from pdr.sim.presets import simulate_preset

    n = spec.val_walks if held_out else spec.walks
    out = []
    for p, preset in enumerate(spec.presets):
        for s, speed in enumerate(spec.speeds):
            for i in range(n):
                seed = spec.seed + 100_000 * held_out + 1000 * p + 100 * s + i
                rng = np.random.default_rng(seed)
                walk = simulate_preset(
                    preset, speed=speed, duration=spec.duration_s, seed=seed,
                    rate=float(rng.choice(spec.rates)), biases=str(rng.choice(spec.biases)),
                )  # fmt: skip
                if abs(walk.rate / rate_hz - 1.0) > 1e-3:
                    walk = resample(walk, rate_hz)
                out.append(
                    dataclasses.replace(
                        labelled(walk, 0, spec.weight, spec.weight), group=f"sim/{preset}/{speed}"
                    )
                )
    return out


class StanceDataModule(L.LightningDataModule):
    """Real pyshoe VICON walks (fixed validation split) and simulated walks for the network.

    Args:
        data_dir: the pyshoe_vicon folder (None: :func:`default_data_dir`).
        val_positions: positions of the validation walks in the sorted folder list.
        max_train_walks: use only the first this many training walks (None: all; for tests).
        hold_out_fold: leave fold ``hold_out_fold`` of ``folds`` of the training walks out of
            training (:func:`pdr.detect.scores.crossval_fold`; fold 2 of 5 is the inner
            validation split), so that recipes can be compared on walks not trained on (model
            selection, ``python -m training crossval``) without touching the validation walks.
        folds: number of folds for ``hold_out_fold``.
        rate_hz: the sample rate the model is for, Hz (the pyshoe walks are at ~200.1 Hz).
        feature_window_s: window of the gravity-direction estimate in the features, s.
        crop_s: length of a training crop (weighted part), s.
        warmup_s: unweighted context before each crop, s (≥ feature window + receptive field).
        ignore_margin: samples each side of a labelled transition with loss weight 0.
        vicon_weight: loss weight of walks whose labels come from the ``vicon`` detector.
        augment: augmentation magnitudes.
        sim: simulated walks added to training (and held out for the export's scores).
        samples_per_epoch: crops per training epoch.
        batch_size: crops per batch.
        num_workers: DataLoader workers.
        seed: seed of the crop sampler.

    """

    def __init__(
        self,
        data_dir: str | None = None,
        val_positions: tuple[int, ...] = VAL_POSITIONS,
        max_train_walks: int | None = None,
        hold_out_fold: int | None = None,
        folds: int = CROSSVAL_FOLDS,
        rate_hz: float = 200.0,
        feature_window_s: float = 1.0,
        crop_s: float = 5.0,
        warmup_s: float = 1.7,
        ignore_margin: int = 3,
        vicon_weight: float = 0.5,
        augment: Augment = Augment(),  # noqa: B008 (frozen dataclass)
        sim: SimSpec = SimSpec(),  # noqa: B008 (frozen dataclass)
        samples_per_epoch: int = 256,
        batch_size: int = 16,
        num_workers: int = 0,
        seed: int = 0,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.data_dir = Path(data_dir) if data_dir else default_data_dir()
        self.rate_hz = rate_hz
        self.window = int(round(feature_window_s * rate_hz))
        self.augment = augment
        self.train_walks: list[LabelledWalk] = []
        self.val_walks: list[LabelledWalk] = []
        self.sim = sim
        self.sim_val_walks: list[LabelledWalk] = []
        self.feature_mean = self.feature_std = None

    def setup(self, stage: str | None = None) -> None:
        """Read the walks and compute the normalization constants on the training walks."""
        if self.train_walks:
            return
        hp = self.hparams
        train_dirs = self.training_dirs()
        _, val_dirs = split_walk_dirs(self.data_dir, hp.val_positions)

        def read(d: Path) -> LabelledWalk:
            return read_labelled(d, hp.ignore_margin, hp.vicon_weight, self.rate_hz)

        self.train_walks = [read(d) for d in train_dirs]
        self.val_walks = [read(d) for d in val_dirs]
        if self.sim.walks:
            self.train_walks += simulated_walks(self.sim, self.rate_hz, held_out=False)
        feats = [
            compute_features(w.gyr, w.acc, w.r_sb, window=self.window, gravity=w.gravity)
            for w in self.train_walks
        ]
        self.feature_mean, self.feature_std = normalization_stats(feats)

    def training_dirs(self) -> list[Path]:
        """Folders of the real walks trained on (``max_train_walks``, ``hold_out_fold``)."""
        hp = self.hparams
        dirs, _ = split_walk_dirs(self.data_dir, hp.val_positions)
        if hp.hold_out_fold is not None:
            held_out = set(crossval_fold([d.name for d in dirs], hp.hold_out_fold, hp.folds))
            dirs = [d for d in dirs if d.name not in held_out]
        return dirs[: hp.max_train_walks]

    def held_out_simulated(self) -> list[LabelledWalk]:
        """Return the held-out simulated walks (simulated on first use)."""
        if not self.sim_val_walks and self.sim.val_walks:
            self.sim_val_walks = simulated_walks(self.sim, self.rate_hz, held_out=True)
        return self.sim_val_walks

    def negative_positive_ratio(self) -> float:
        """Weighted count of swing over stance samples in the training walks (BCE pos_weight)."""
        pos = sum(float(np.sum(w.weight * w.stance)) for w in self.train_walks)
        neg = sum(float(np.sum(w.weight * ~w.stance)) for w in self.train_walks)
        return neg / max(pos, 1.0)

    def train_dataloader(self) -> DataLoader:
        """Random augmented crops, ``samples_per_epoch`` per epoch."""
        hp = self.hparams
        warmup = max(int(round(hp.warmup_s * self.rate_hz)), feature_context(self.window))
        ds = CropDataset(
            self.train_walks, int(round(hp.crop_s * self.rate_hz)), warmup, self.window,
            self.feature_mean, self.feature_std, self.augment, self.rate_hz,
        )  # fmt: skip
        return DataLoader(
            ds, batch_size=hp.batch_size, sampler=SeedSampler(hp.samples_per_epoch, hp.seed),
            num_workers=hp.num_workers, persistent_workers=hp.num_workers > 0,
        )  # fmt: skip

    def val_dataloader(self) -> DataLoader:
        """Serve the validation walks, whole, one per batch."""
        ds = WholeWalkDataset(self.val_walks, self.window, self.feature_mean, self.feature_std)
        return DataLoader(ds, batch_size=1)

    def state_dict(self) -> dict:
        """Return what the checkpoint keeps for export: features, normalization, data."""
        return {
            "rate_hz": self.rate_hz,
            "feature_window": self.window,
            "feature_mean": np.asarray(self.feature_mean).tolist(),
            "feature_std": np.asarray(self.feature_std).tolist(),
            "train_walks": [w.name for w in self.train_walks],
            "val_walks": [w.name for w in self.val_walks],
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore the normalization constants (resuming a run)."""
        self.feature_mean = np.asarray(state["feature_mean"])
        self.feature_std = np.asarray(state["feature_std"])
