"""The in-memory walk: one recording of a foot-mounted IMU array, per ``docs/walk-format.md``.

Shapes: T samples, K sensors. Units SI: s, rad/s, m/s², m. Sensor readings are in each sensor's
own frame S_i; the reference pose is of the tracked point in the local level frame L (z up).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class ArrayGeometry:
    """Geometry of a rigid IMU array.

    Attributes:
        name: a label, e.g. ``"mimu22bt"``.
        p_b: ``(K, 3)`` m, position of sensor i in the body frame B.
        r_sb: ``(K, 3, 3)``, rotation R^{S_i B} mapping body-frame vectors into sensor frame S_i.
        ranges: ``(K, 2)`` each sensor's measurement range (± rad/s of the gyro, ± m/s² of the
            accelerometer; NaN where not given), from array.json's optional ``range``, or None.
    """

    name: str
    p_b: np.ndarray
    r_sb: np.ndarray
    ranges: np.ndarray | None = None

    @property
    def n_sensors(self) -> int:
        """Number of sensors K."""
        return int(self.p_b.shape[0])

    @classmethod
    def single(cls) -> ArrayGeometry:
        """A single IMU at the body origin, sensor frame = body frame."""
        return cls("single", np.zeros((1, 3)), np.eye(3)[None].copy())


@dataclass
class Walk:
    """One recording.

    Attributes:
        t: ``(T,)`` s, strictly increasing sample times.
        gyr: ``(T, K, 3)`` rad/s, gyroscope i in S_i; NaN = not measured.
        acc: ``(T, K, 3)`` m/s², specific force in S_i (+g up at rest); NaN = not measured.
        array: the array geometry (K sensors).
        stance: ``(T,)`` bool labels (foot at rest), or None.
        ref_p: ``(T, 3)`` m reference position in L (NaN where not tracked), or None.
        ref_q: ``(T, 4)`` reference q^LB, scalar first, or None.
        bias_g: ``(T, K, 3)`` rad/s true gyro biases in S_i (simulated data), or None.
        bias_a: ``(T, K, 3)`` m/s² true accelerometer biases in S_i, or None.
        meta: the contents of meta.json (``name``, ``source``, ``license``, ``notes``,
            ``gravity``, …).
        extra: further per-sample columns of imu.csv kept verbatim, name → ``(T,)``.
        dropped_sensors: sensors the reader found dead and dropped (their readings are NaN).
        screen: what the reader's value screens found and did (:func:`pdr.data.screen.
            screen_values`: ``glitches``, ``dropped``, ``clipped``); empty for a walk not read.
    """

    t: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    array: ArrayGeometry
    stance: np.ndarray | None = None
    ref_p: np.ndarray | None = None
    ref_q: np.ndarray | None = None
    bias_g: np.ndarray | None = None
    bias_a: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    dropped_sensors: tuple[int, ...] = ()
    screen: dict = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        """Number of samples T."""
        return int(self.t.shape[0])

    @property
    def n_sensors(self) -> int:
        """Number of sensors K."""
        return int(self.gyr.shape[1])

    @property
    def name(self) -> str:
        """The walk's name from meta.json (or ``"walk"``)."""
        return str(self.meta.get("name", "walk"))

    @property
    def duration(self) -> float:
        """Duration in s."""
        return float(self.t[-1] - self.t[0]) if self.n_samples else 0.0

    @property
    def rate(self) -> float:
        """Median sample rate in Hz."""
        return float(1.0 / np.median(np.diff(self.t)))

    def gravity(self, default: float = 9.81) -> float:
        """Local gravity magnitude (m/s²) from meta.json, else ``default``."""
        return float(self.meta.get("gravity", default))

    def select(self, index: np.ndarray | slice) -> Walk:
        """A walk with only the samples ``index`` (a slice or an index/boolean array)."""

        def take(a):
            return None if a is None else a[index]

        return dataclasses.replace(
            self,
            t=self.t[index], gyr=self.gyr[index], acc=self.acc[index], stance=take(self.stance),
            ref_p=take(self.ref_p), ref_q=take(self.ref_q), bias_g=take(self.bias_g),
            bias_a=take(self.bias_a), extra={k: v[index] for k, v in self.extra.items()},
            meta=dict(self.meta),
        )  # fmt: skip


@dataclass
class WalkBatch:
    """B walks padded to a common length T, as torch tensors for the smoother and detectors.

    Attributes:
        t: ``(B, T)`` s; padding repeats the last time.
        gyr: ``(B, T, K, 3)`` rad/s in S_i; NaN where not measured or padded.
        acc: ``(B, T, K, 3)`` m/s² in S_i; NaN where not measured or padded.
        mask: ``(B, T)`` bool, True on real samples.
        lengths: ``(B,)`` number of real samples per walk.
        p_b: ``(K, 3)`` m and r_sb ``(K, 3, 3)``: the (shared) array geometry.
        stance: ``(B, T)`` float in [0, 1] (labels or probabilities), 0 on padding, or None.
    """

    t: torch.Tensor
    gyr: torch.Tensor
    acc: torch.Tensor
    mask: torch.Tensor
    lengths: torch.Tensor
    p_b: torch.Tensor
    r_sb: torch.Tensor
    stance: torch.Tensor | None = None


def to_batch(
    walks: list[Walk],
    stance: list[np.ndarray] | None = None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> WalkBatch:
    """Stack walks of one array geometry into a padded :class:`WalkBatch`.

    Args:
        walks: B walks, all with the same array geometry (K sensors).
        stance: per-walk ``(T_b,)`` stance masks or probabilities overriding the walks' labels;
            None uses each walk's ``stance`` labels where all walks have them.
        dtype: floating dtype of the tensors (None: float64).
        device: torch device.
    """
    from pdr.extras import require

    torch = require("torch", "pdr.data.to_batch")  # here: the data layer loads without torch

    dtype = torch.float64 if dtype is None else dtype
    if not walks:
        raise ValueError("to_batch needs at least one walk")
    geo = walks[0].array
    for w in walks[1:]:
        if w.array.n_sensors != geo.n_sensors or not (
            np.allclose(w.array.p_b, geo.p_b) and np.allclose(w.array.r_sb, geo.r_sb)
        ):
            raise ValueError(
                f"walks in one batch must share the array geometry: {w.name!r} differs "
                f"from {walks[0].name!r}"
            )
    n = max(w.n_samples for w in walks)
    b, k = len(walks), geo.n_sensors
    t = np.empty((b, n))
    gyr = np.full((b, n, k, 3), np.nan)
    acc = np.full((b, n, k, 3), np.nan)
    mask = np.zeros((b, n), dtype=bool)
    if stance is None and all(w.stance is not None for w in walks):
        stance = [w.stance for w in walks]
    st = np.zeros((b, n)) if stance is not None else None
    for i, w in enumerate(walks):
        m = w.n_samples
        t[i, :m] = w.t
        t[i, m:] = w.t[-1]
        gyr[i, :m] = w.gyr
        acc[i, :m] = w.acc
        mask[i, :m] = True
        if st is not None:
            if len(stance[i]) != m:
                raise ValueError(
                    f"stance for {w.name!r} has {len(stance[i])} samples, the walk has {m}"
                )
            st[i, :m] = stance[i]

    def f(a):
        return torch.as_tensor(a, dtype=dtype, device=device)

    return WalkBatch(
        t=f(t), gyr=f(gyr), acc=f(acc),
        mask=torch.as_tensor(mask, device=device),
        lengths=torch.as_tensor([w.n_samples for w in walks], device=device),
        p_b=f(geo.p_b), r_sb=f(geo.r_sb), stance=None if st is None else f(st),
    )  # fmt: skip
