"""Walking paths: where the simulated foot is put down (its footprints) and which way it points.

A footprint is the still pose of one stance: heel (body origin) position in L and heading. Flat
paths are curves of straight pieces and circular arcs walked at arc-length steps of one stride;
the foot points along the curve's tangent, turned out by the gait's toe-out angle. Stairs put the
foot on every second step (step over step).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from pdr.sim.gait import GaitConfig

PathKind = Literal["rectangle", "straight", "figure8", "random", "stairs"]
PATHS: tuple[str, ...] = get_args(PathKind)


@dataclass(frozen=True)
class PathConfig:
    """The path of a walk.

    Attributes:
        kind: ``rectangle`` (the paper's trial: laps of a ``width`` × ``depth`` rectangle walked
            counter-clockwise, corners rounded with ``corner_radius``), ``straight`` (``length``
            m along +x), ``figure8`` (laps of two tangent circles of radius ``loop_radius``),
            ``random`` (``length`` m of random straight pieces and turns) or ``stairs``
            (``laps`` straight flights of ``steps`` steps up, with flat landings between).
        laps: laps of a closed path, or flights of stairs.
        length: m, length of a straight or random path.
        duration: s, ask for a walk of about this duration instead (whole laps or flights for
            closed paths and stairs); None uses ``laps``/``length``.
        width: m, long side of the rectangle (along x).
        depth: m, short side of the rectangle (along y).
        corner_radius: m, radius of the rectangle's rounded corners.
        loop_radius: m, radius of the figure-8 circles.
        stride_scale: factor on the gait's mean stride length (people shorten their strides on a
            tight path).
        steps: steps per flight of stairs (even: the foot lands on every second one).
        rise: m, height of one step.
        tread: m, depth of one step.
    """

    kind: PathKind = "rectangle"
    laps: int = 10
    length: float = 20.0
    duration: float | None = None
    width: float = 3.5
    depth: float = 1.5
    corner_radius: float = 0.25
    loop_radius: float = 2.0
    stride_scale: float = 1.0
    steps: int = 12
    rise: float = 0.17
    tread: float = 0.28

    def __post_init__(self) -> None:
        if self.kind not in PATHS:
            raise ValueError(f"unknown path kind {self.kind!r}; known: {', '.join(PATHS)}")
        if self.laps < 1 or self.length <= 0 or self.stride_scale <= 0:
            raise ValueError("need laps >= 1, length > 0 and stride_scale > 0")
        if not 0 < 2 * self.corner_radius <= min(self.width, self.depth):
            raise ValueError("need 0 < 2 corner_radius <= the rectangle's sides")
        if self.steps < 2 or self.steps % 2:
            raise ValueError(f"steps must be even and >= 2, got {self.steps}")
        if self.duration is not None and self.duration <= 0:
            raise ValueError(f"duration must be positive, got {self.duration}")


@dataclass(frozen=True)
class Footprints:
    """The n+1 stance poses of n strides.

    Attributes:
        heel_l: ``(n+1, 3)`` m, heel (body origin) position in L.
        yaw: ``(n+1,)`` rad, heading about L's z axis, unwrapped (laps accumulate 2π).
    """

    heel_l: np.ndarray
    yaw: np.ndarray

    @property
    def n_strides(self) -> int:
        """Number of strides n."""
        return len(self.yaw) - 1


def _curve(segments: list[tuple[float, float]], s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(N, 2)`` and tangent headings ``(N,)`` at arc lengths ``s`` of a planar curve.

    The curve starts at the origin heading +x and is made of ``(length, curvature)`` pieces
    (curvature 0: straight; > 0: turning left).
    """
    lengths = np.array([seg[0] for seg in segments])
    kappa = np.array([seg[1] for seg in segments])
    s0 = np.concatenate(([0.0], np.cumsum(lengths)[:-1]))
    h0 = np.concatenate(([0.0], np.cumsum(lengths * kappa)[:-1]))
    # Piece start points: chord of each piece, accumulated.
    h1 = h0 + lengths * kappa
    curved = kappa != 0
    kc = np.where(curved, kappa, 1.0)
    dx = np.where(curved, (np.sin(h1) - np.sin(h0)) / kc, lengths * np.cos(h0))
    dy = np.where(curved, (np.cos(h0) - np.cos(h1)) / kc, lengths * np.sin(h0))
    x0 = np.concatenate(([0.0], np.cumsum(dx)[:-1]))
    y0 = np.concatenate(([0.0], np.cumsum(dy)[:-1]))
    i = np.clip(np.searchsorted(s0, s, side="right") - 1, 0, len(segments) - 1)
    ds = s - s0[i]
    h = h0[i] + kappa[i] * ds
    k = kc[i]
    x = x0[i] + np.where(curved[i], (np.sin(h) - np.sin(h0[i])) / k, ds * np.cos(h0[i]))
    y = y0[i] + np.where(curved[i], (np.cos(h0[i]) - np.cos(h)) / k, ds * np.sin(h0[i]))
    return np.stack((x, y), axis=-1), h


def _segments(path: PathConfig, laps: int, length: float, rng: np.random.Generator):
    if path.kind == "rectangle":
        r = path.corner_radius
        arc = (0.5 * np.pi * r, 1.0 / r)
        lap = [(path.width - 2 * r, 0.0), arc, (path.depth - 2 * r, 0.0), arc] * 2
        return lap * laps
    if path.kind == "figure8":
        r = path.loop_radius
        return [(2 * np.pi * r, 1.0 / r), (2 * np.pi * r, -1.0 / r)] * laps
    if path.kind == "straight":
        return [(length, 0.0)]
    segs, total = [], 0.0
    while total < length:  # random: alternating straight pieces and turns of random radius
        straight = rng.uniform(1.0, 4.0)
        radius = rng.uniform(0.75, 3.0)
        angle = rng.uniform(np.deg2rad(30), np.deg2rad(150))
        segs += [(straight, 0.0), (radius * angle, rng.choice((-1.0, 1.0)) / radius)]
        total += straight + radius * angle
    return segs


def _loop_length(path: PathConfig) -> float:
    if path.kind == "rectangle":
        return 2 * (path.width + path.depth) - (8 - 2 * np.pi) * path.corner_radius
    return 4 * np.pi * path.loop_radius


def _stairs(path: PathConfig, stride: float, flights: int, rng: np.random.Generator):
    """Heel positions ``(n+1, 3)``: 2 flat strides, then flights with 2-stride landings."""
    approach, heel_in = 0.35, 0.04  # m: last flat footprint to first riser; heel to riser
    x, z, pts = 0.0, 0.0, [(0.0, 0.0)]
    for f in range(flights):
        for _ in range(2 if f == 0 else 1):
            x += stride * (1 + 0.025 * rng.standard_normal())
            pts.append((x, z))
        riser = x + approach
        for j in range(2, path.steps + 1, 2):
            pts.append((riser + (j - 1) * path.tread + heel_in, z + j * path.rise))
        x, z = pts[-1]
        x += stride * (1 + 0.025 * rng.standard_normal())
        pts.append((x, z))
    p = np.array(pts)
    return np.stack((p[:, 0], np.zeros(len(p)), p[:, 1]), axis=-1)


def plan_footprints(
    path: PathConfig, gait: GaitConfig, walk_time: float | None, rng: np.random.Generator
) -> Footprints:
    """The footprints of a walk along ``path``.

    Args:
        path: the path.
        gait: the gait (its mean stride and cycle size the strides; its toe-out angle and
            heading scatter turn the foot).
        walk_time: s, time to fill with strides (from ``path.duration``), or None.
        rng: source of the stride-length, heading and random-path variability.
    """
    stride = gait.stride * path.stride_scale
    n_time = None if walk_time is None else max(1, round(walk_time / gait.cycle))
    if path.kind == "stairs":
        per_flight = path.steps // 2 + 2
        flights = path.laps if n_time is None else max(1, round((n_time - 1) / per_flight))
        heel = _stairs(path, stride, flights, rng)
        tangent = np.zeros(len(heel))
    else:
        laps, length = path.laps, path.length
        if n_time is not None and path.kind in ("rectangle", "figure8"):
            laps = max(1, round(n_time * stride / _loop_length(path)))
        elif n_time is not None:
            length = n_time * stride
        segs = _segments(path, laps, length, rng)
        total = length if path.kind in ("straight", "random") else sum(s[0] for s in segs)
        n = max(1, round(total / stride))
        d = stride * (1.0 + gait.stride_cv * rng.standard_normal(n).clip(-3.0, 3.0))
        s = np.concatenate(([0.0], np.cumsum(d * (total / d.sum()))))
        s[-1] = total
        xy, tangent = _curve(segs, s)
        heel = np.concatenate((xy, np.zeros((len(s), 1))), axis=-1)
    scatter = np.deg2rad(gait.yaw_sd_deg) * rng.standard_normal(len(tangent)).clip(-3.0, 3.0)
    return Footprints(heel, tangent - np.deg2rad(gait.toe_out_deg) + scatter)
