"""The streaming learned detector at any rate (:class:`ResampledStanceStream`)."""

import dataclasses
import functools
import warnings

import numpy as np
import pytest

from pdr.detect.onnx_detector import OnnxStanceDetector, ResampledStanceStream, StanceStream
from pdr.detect.registry import learned_proba
from pdr.resources import model_path
from pdr.sim import simulate_preset
from pdr.sim.sensors import SensorConfig

GRID = np.arange(0.5, 9.5, 0.01)  # s, the common time grid of the F1 comparisons
F32_ROUNDOFF = 1e-6  # probabilities in [0, 1]: a few float32 ulps of 1


@pytest.fixture(scope="module")
def det():
    path = model_path("stance_detector.onnx")
    if not path.is_file():
        pytest.skip(f"the shipped learned stance model {path} is not there yet")
    return OnnxStanceDetector(path)


@functools.cache
def sim(rate, jitter=0.0):
    """The same 10-s walk at ``rate`` Hz (60: every other sample of 120 Hz); ``jitter``:
    standard deviation of the sampling instants as a fraction of the period."""
    step = 2 if rate < 100 else 1
    sensors = SensorConfig(jitter=jitter / (rate * step))
    walk = simulate_preset(
        "random", duration=10.0, seed=2, rate=rate * step, array="single", sensors=sensors
    )
    fields = ("t", "gyr", "acc", "stance")
    return dataclasses.replace(walk, **{f: getattr(walk, f)[::step] for f in fields})


def run(det, t, gyr, acc, rate, chunk, times=True):
    """Stream readings in chunks of ``chunk`` samples; returns (probabilities, stream)."""
    s = det.stream(np.eye(3)[None], rate_hz=rate)
    times = times and isinstance(s, ResampledStanceStream)  # StanceStream takes no times
    n = len(gyr)
    parts = [
        s.push(gyr[i : i + chunk], acc[i : i + chunk], *([t[i : i + chunk]] if times else []))
        for i in range(0, n, chunk)
    ]
    return np.concatenate([*parts, s.flush()]), s


def f1(walk, p, threshold):
    at = np.clip(np.searchsorted(walk.t, GRID), 0, walk.n_samples - 1)
    det, true = p[at] >= threshold, walk.stance[at]
    return 2 * (det & true).sum() / (det.sum() + true.sum())


def test_the_stream_class_follows_the_rate(det):
    r_sb = np.eye(3)[None]
    for rate in (None, 200.0, 209.0):
        s = det.stream(r_sb, rate_hz=rate)
        assert type(s) is StanceStream and s.latency_s == det.lookahead / det.rate_hz
    for rate in (60.0, 100.0, 1000.0):
        s = det.stream(r_sb, rate_hz=rate)
        assert isinstance(s, ResampledStanceStream) and s.rate_hz == rate
        assert det.lookahead / det.rate_hz < s.latency_s < 0.1
    with pytest.raises(ValueError, match="positive"):
        det.stream(r_sb, rate_hz=-100.0)


@pytest.mark.parametrize("rate", [60.0, 1000.0])
def test_output_does_not_depend_on_chunking(det, rate):
    # 2.5 s (the first step included) with jittered times and missing samples, so that the
    # filter (at 1 kHz), its restarts after gaps and the interpolation are all exercised
    w = sim(rate, jitter=0.2)
    n = int(2.5 * rate)
    gyr, acc = w.gyr[:n].copy(), w.acc[:n].copy()
    gyr[n // 2 : n // 2 + n // 20, 0, 1] = np.nan
    acc[n // 3] = np.nan
    whole, _ = run(det, w.t[:n], gyr, acc, rate, n)
    assert whole.dtype == np.float32 and whole.shape == (n,)
    assert np.isfinite(whole).all() and whole.std() > 0.1
    # chunks run the float32 network on inputs of other lengths, whose kernels may round
    # differently on another CPU: equal to float32 round-off, not bit for bit
    for chunk in (1, 7, 100):
        np.testing.assert_allclose(run(det, w.t[:n], gyr, acc, rate, chunk)[0], whole,
                                   rtol=0, atol=F32_ROUNDOFF)  # fmt: skip
    # t=None: the times n / rate_hz
    implied, _ = run(det, np.arange(n) / rate, gyr, acc, rate, 7)
    np.testing.assert_array_equal(run(det, None, gyr, acc, rate, 7, times=False)[0], implied)


@pytest.mark.parametrize("rate", [60.0, 1000.0])
def test_stream_is_causal_with_its_stated_latency(det, rate):
    w = sim(rate, jitter=0.2)
    p, s = run(det, w.t, w.gyr, w.acc, rate, int(0.1 * rate))
    t_c = 4.0
    early, late = w.t <= t_c, w.t > t_c + s.latency_s
    # every output up to t_c is out once the inputs up to t_c + latency_s are in
    s2 = det.stream(np.eye(3)[None], rate_hz=rate)
    out = s2.push(w.gyr[~late], w.acc[~late], w.t[~late])
    assert len(out) >= early.sum()
    # changing the later inputs does not change them
    gyr, acc = w.gyr.copy(), w.acc.copy()
    gyr[late], acc[late] = -gyr[late], 0.5 * acc[late]
    p2, _ = run(det, w.t, gyr, acc, rate, int(0.1 * rate))
    np.testing.assert_array_equal(p2[early], p[early])
    assert np.abs(p2 - p)[w.t < t_c + 1.0].max() > 0.1  # but it does change those just after


def test_f1_is_the_same_from_60_to_1000_hz_and_as_the_whole_walk(det):
    f1_stream, f1_whole = [], []
    for rate in (60.0, 100.0, 200.0, 400.0, 1000.0):
        w = sim(rate)
        p, _ = run(det, w.t, w.gyr, w.acc, rate, int(round(0.1 * rate)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the note on resampling
            whole = learned_proba(det, w)
        f1_stream.append(f1(w, p, det.threshold))
        f1_whole.append(f1(w, whole, det.threshold))
    f1_stream, f1_whole = np.array(f1_stream), np.array(f1_whole)
    assert f1_stream.min() > 0.9 and np.ptp(f1_stream) < 0.03, f1_stream
    assert np.abs(f1_stream - f1_whole).max() < 0.03, (f1_stream, f1_whole)


@pytest.mark.parametrize("rate", [100.0, 1000.0])
def test_irregular_time_stamps_give_the_same_f1(det, rate):
    chunk = int(0.1 * rate)
    regular, jittered = sim(rate), sim(rate, jitter=0.2)  # sd 20 % of the period
    assert np.ptp(np.diff(jittered.t)) > 0.5 / rate
    f = [f1(w, run(det, w.t, w.gyr, w.acc, rate, chunk)[0], det.threshold)
         for w in (regular, jittered)]  # fmt: skip
    assert f[0] > 0.9 and abs(f[1] - f[0]) < 0.03, f


def test_missing_samples_do_not_poison_the_filter(det):
    w = sim(1000.0)
    gyr, acc = w.gyr.copy(), w.acc.copy()
    gap = (w.t >= 3.0) & (w.t < 3.3)
    gyr[gap], acc[gap] = np.nan, np.nan
    gyr[w.t.searchsorted(3.5), 0, 2] = np.nan
    clean, _ = run(det, w.t, w.gyr, w.acc, 1000.0, 100)
    p, _ = run(det, w.t, gyr, acc, 1000.0, 100)
    assert np.isfinite(p).all()
    # features see 1 s back, the network 0.635 s: 2 s after the gap the output is as without it
    after = w.t > 5.5
    np.testing.assert_allclose(p[after], clean[after], atol=1e-4)


def test_time_stamps_must_increase(det):
    s = det.stream(np.eye(3)[None], rate_hz=100.0)
    x = np.zeros((3, 1, 3))
    s.push(x, x, np.array([0.0, 0.01, 0.02]))
    with pytest.raises(ValueError, match=r"sample 5: t = 0.03 s is not after .* 0.04 s"):
        s.push(x, x, np.array([0.03, 0.04, 0.03]))
    with pytest.raises(ValueError, match=r"sample 3: t = 0.02 s is not after .* 0.02 s"):
        s.push(x, x, np.array([0.02, 0.03, 0.04]))
    with pytest.raises(ValueError, match=r"sample 3: t = nan s"):
        s.push(x, x, np.array([np.nan, 0.03, 0.04]))
    with pytest.raises(ValueError, match=r"t must be \(3,\)"):
        s.push(x, x, np.array([0.03, 0.04]))
    assert len(s.push(x, x)) + len(s.flush()) == 6  # t=None after 0.02 s: 0.03, 0.04, 0.05
    with pytest.raises(RuntimeError, match="flushed"):
        s.push(x, x)


def stream_all(det, t, gyr, acc, chunk, rate=None):
    """Stream with time stamps (None: without) in chunks of ``chunk``; (probabilities, stream)."""
    s = det.stream(np.eye(3)[None], rate_hz=rate)
    parts = [
        s.push(gyr[i : i + chunk], acc[i : i + chunk], None if t is None else t[i : i + chunk])
        for i in range(0, len(gyr), chunk)
    ]
    return np.concatenate([*parts, s.flush()]), s


def test_stance_stream_takes_regular_time_stamps_and_ignores_them(det):
    w = sim(200.0)
    plain, _ = stream_all(det, None, w.gyr, w.acc, 100)
    for chunk in (1, 7, 100):
        p, s = stream_all(det, w.t, w.gyr, w.acc, chunk, rate=200.0)
        assert type(s) is StanceStream and not s.resampled and s.resampled_from is None
        assert s.latency_s == det.lookahead / det.rate_hz
        np.testing.assert_allclose(p, plain, rtol=0, atol=F32_ROUNDOFF)  # other chunk lengths
    np.testing.assert_allclose(plain, det.predict_proba(w.t, w.gyr, w.acc, np.eye(3)[None]),
                               atol=1e-6)  # fmt: skip
    # time stamps rounded to 1 ms at 205 Hz (intervals of 4 and 5 ms) are regular too
    w205 = sim(205.0)
    t_ms = np.round(w205.t, 3)
    assert set(np.round(np.diff(t_ms), 3)) == {0.004, 0.005}
    p, s = stream_all(det, t_ms, w205.gyr, w205.acc, 7, rate=205.0)
    assert not s.resampled
    np.testing.assert_array_equal(p, stream_all(det, None, w205.gyr, w205.acc, 7)[0])


def test_late_or_early_samples_and_a_clock_off_its_rate_stay_on_the_uniform_path(det):
    # as in the pyshoe walks: a sample late by 0.7 period, the next one on time; one late by
    # 0.55 and the next by 0.76; one early by 0.35; and a clock 4 % slow
    w = sim(200.0)
    k = np.arange(w.n_samples)
    t = k / 200.0 * 1.04
    for i, late in ((300, 0.7), (700, 0.55), (701, 0.76), (1200, -0.35)):
        t[i] += late / 200.0 * 1.04
    p, s = stream_all(det, t, w.gyr, w.acc, 7, rate=200.0)
    assert not s.resampled
    np.testing.assert_array_equal(p, stream_all(det, None, w.gyr, w.acc, 7)[0])


def irregular_200hz():
    """The 10-s walk at 200 Hz with 2 % of the samples dropped and a 0.3-s pause at 5 s."""
    sensors = SensorConfig(drop=0.02, jitter=0.05 / 200)
    w = simulate_preset("random", duration=10.0, seed=2, rate=200.0, array="single",
                        sensors=sensors)  # fmt: skip
    keep = (w.t < 5.0) | (w.t >= 5.3)
    fields = ("t", "gyr", "acc", "stance")
    return dataclasses.replace(w, **{f: getattr(w, f)[keep] for f in fields})


def test_irregular_200_hz_time_stamps_take_the_resampled_path(det):
    w = irregular_200hz()
    n = w.n_samples
    period = np.diff(w.t) * 200.0
    drop = int(np.flatnonzero(period > 1.5)[0]) + 1  # the first sample after a dropped one
    assert 10 < drop < n // 2 and period.max() > 50  # a dropped sample early, the pause later
    whole, s = stream_all(det, w.t, w.gyr, w.acc, n, rate=200.0)
    assert type(s) is StanceStream and s.resampled
    # the third sample off the grid in a row switches
    first = s.resampled_from
    assert first == drop + 2, (first, drop)
    assert whole.dtype == np.float32 and whole.shape == (n,) and np.isfinite(whole).all()
    # the output does not depend on the chunking, the switch included
    for chunk in (1, 7, first, 100):
        np.testing.assert_allclose(stream_all(det, w.t, w.gyr, w.acc, chunk, 200.0)[0], whole,
                                   rtol=0, atol=F32_ROUNDOFF)  # fmt: skip
    # before the switch it is the uniform path's (the whole-walk output); the probabilities not
    # out at the switch come from the resampled path, started warm on the samples before it
    uniform = det.predict_proba(w.t, w.gyr, w.acc, np.eye(3)[None])
    out = first - det.lookahead
    np.testing.assert_allclose(whole[:out], uniform[:out], rtol=0, atol=F32_ROUNDOFF)
    np.testing.assert_allclose(whole[out:first], uniform[out:first], atol=1e-3)
    assert det.lookahead / det.rate_hz < s.latency_s < 0.1
    # and it detects the stance as well as on the regular walk, the pause left out
    regular, _ = stream_all(det, None, sim(200.0).gyr, sim(200.0).acc, 20)
    assert abs(f1(w, whole, det.threshold) - f1(sim(200.0), regular, det.threshold)) < 0.03


def test_a_resampled_stance_stream_keeps_its_stated_latency_and_causality(det):
    w = irregular_200hz()
    p, s = stream_all(det, w.t, w.gyr, w.acc, 20, rate=200.0)
    t_c = 4.0
    early, late = w.t <= t_c, w.t > t_c + s.latency_s
    s2 = det.stream(np.eye(3)[None], rate_hz=200.0)
    out = s2.push(w.gyr[~late], w.acc[~late], w.t[~late])
    assert s2.resampled and len(out) >= early.sum()
    np.testing.assert_allclose(out[: early.sum()], p[early], rtol=0, atol=F32_ROUNDOFF)


def test_stance_stream_checks_its_time_stamps(det):
    s = det.stream(np.eye(3)[None])
    x = np.zeros((3, 1, 3))
    s.push(x, x, np.array([0.0, 0.005, 0.01]))
    with pytest.raises(ValueError, match=r"sample 5: t = 0.015 s is not after .* 0.02 s"):
        s.push(x, x, np.array([0.015, 0.02, 0.015]))
    with pytest.raises(ValueError, match=r"t must be \(3,\)"):
        s.push(x, x, np.array([0.015, 0.02]))
    with pytest.raises(ValueError, match=r"gyr and acc must be \(n, 1, 3\)"):
        s.push(np.zeros((3, 2, 3)), np.zeros((3, 2, 3)))
    assert not s.resampled
    assert len(s.push(x, x)) + len(s.flush()) == 6  # t=None: 0.015, 0.02, 0.025 s
    assert len(s.flush()) == 0
    with pytest.raises(RuntimeError, match="flushed"):
        s.push(x, x)


def test_real_200_hz_walks_stream_as_they_run_whole(det, shared_data):
    # the pyshoe validation walks, with their own time stamps (late-then-early samples of up
    # to 1.36 periods in two of them): no switch, and the stream is the whole-walk output
    from pdr.bench.datasets import load_walks
    from pdr.detect.scores import PYSHOE_VALIDATION

    walks = load_walks("pyshoe", PYSHOE_VALIDATION, root=shared_data)
    jittery = [w for w in walks if np.abs(np.diff(w.t) * 200.0 - 1.0).max() > 0.25]
    assert len(jittery) == 2
    for w in walks:
        g = w.gravity()
        s = det.stream(w.array.r_sb, gravity=g, rate_hz=w.rate)
        parts = [s.push(w.gyr[i : i + 20], w.acc[i : i + 20], w.t[i : i + 20])
                 for i in range(0, w.n_samples, 20)]  # fmt: skip
        assert not s.resampled, w.name
        whole = det.predict_proba(w.t, w.gyr, w.acc, w.array.r_sb, gravity=g)
        np.testing.assert_allclose(np.concatenate([*parts, s.flush()]), whole, atol=1e-5)
