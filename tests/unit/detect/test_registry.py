import dataclasses
import warnings

import numpy as np
import pytest

from pdr.data.walk import ArrayGeometry, Walk
from pdr.detect import classical as C
from pdr.detect.postprocess import min_stance
from pdr.detect.registry import (
    DETECTORS,
    StanceResult,
    classical_config,
    detect_stance,
    stance_mask,
    tune_threshold,
)
from pdr.errors import PdrError
from pdr.resources import model_path

G = 9.81


def gait_walk(rng, rate=200.0, n_steps=4, gravity=None, k=1):
    """Rest 0.5 s, then alternating 0.6 s swing / 0.4 s stance; labels mark the rest."""
    n_rest, n_swing, n_stance = int(0.5 * rate), int(0.6 * rate), int(0.4 * rate)
    label = [np.ones(n_rest, bool)]
    for _ in range(n_steps):
        label += [np.zeros(n_swing, bool), np.ones(n_stance, bool)]
    label = np.concatenate(label)
    n = len(label)
    g = G if gravity is None else gravity
    acc = np.tile([0.0, 0.0, -g], (n, 1)) + rng.normal(scale=0.01, size=(n, 3))
    gyr = rng.normal(scale=0.002, size=(n, 3))
    acc[~label] += rng.normal(scale=4.0, size=((~label).sum(), 3))
    gyr[~label] += rng.normal(scale=3.0, size=((~label).sum(), 3))
    geo = ArrayGeometry("test", np.zeros((k, 3)), np.tile(np.eye(3), (k, 1, 1)))
    meta = {"name": "synthetic"} | ({} if gravity is None else {"gravity": gravity})
    return Walk(
        t=np.arange(n) / rate,
        gyr=np.repeat(gyr[:, None], k, axis=1),
        acc=np.repeat(acc[:, None], k, axis=1),
        array=geo,
        stance=label,
        meta=meta,
    )


@pytest.mark.parametrize("name", C.CLASSICAL_DETECTORS)
@pytest.mark.parametrize("mode", ["sliding", "pyshoe"])
def test_classical_detectors_find_the_stance_phases(name, mode):
    walk = gait_walk(np.random.default_rng(0))
    r = detect_stance(walk, name, window_mode=mode)
    assert isinstance(r, StanceResult) and r.detector == name and r.p_stance is None
    cfg = classical_config(name, mode)
    assert r.threshold == cfg.threshold
    assert r.stance.shape == r.statistic.shape == (walk.n_samples,) and r.stance.dtype == bool
    np.testing.assert_array_equal(r.stance, r.statistic < cfg.threshold)
    assert r.n_phases == 5
    # away from the phase edges (one window), detection equals the labels
    margin = cfg.window_samples(walk.rate)
    edges = np.flatnonzero(np.diff(walk.stance.astype(int)) != 0)
    far = np.ones(walk.n_samples, bool)
    for e in edges:
        far[max(e - margin, 0) : e + margin + 1] = False
    np.testing.assert_array_equal(r.stance[far], walk.stance[far])


def test_threshold_window_and_config_overrides():
    walk = gait_walk(np.random.default_rng(1))
    base = detect_stance(walk, "shoe")
    r = detect_stance(walk, "shoe", threshold=10.0)
    np.testing.assert_array_equal(r.statistic, base.statistic)
    np.testing.assert_array_equal(r.stance, base.statistic < 10.0)
    r = detect_stance(walk, "shoe", window=9)
    cfg = C.DEFAULTS["shoe"]
    expected = C.classical_statistic(
        "shoe", walk.gyr, walk.acc, walk.array.r_sb, cfg, window=9, gravity=G
    )
    np.testing.assert_array_equal(r.statistic, expected)
    cfg = dataclasses.replace(cfg, sigma_a=1.0, threshold=3.0)
    r = detect_stance(walk, "shoe", config=cfg)
    assert r.threshold == 3.0
    expected = C.classical_statistic(
        "shoe", walk.gyr, walk.acc, walk.array.r_sb, cfg, window=5, gravity=G
    )
    np.testing.assert_array_equal(r.statistic, expected)


def test_window_follows_the_sample_rate():
    walk = gait_walk(np.random.default_rng(2), rate=800.0)
    r = detect_stance(walk, "ared")
    cfg = C.DEFAULTS["ared"]
    w = round(cfg.window_s * 800.0)
    expected = C.classical_statistic("ared", walk.gyr, walk.acc, walk.array.r_sb, cfg, window=w,
                                     gravity=G)  # fmt: skip
    np.testing.assert_array_equal(r.statistic, expected)


def test_gravity_comes_from_the_walk():
    walk = gait_walk(np.random.default_rng(3), gravity=9.70)
    r = detect_stance(walk, "shoe")
    cfg = C.DEFAULTS["shoe"]
    expected = C.classical_statistic(
        "shoe", walk.gyr, walk.acc, walk.array.r_sb, cfg, window=5, gravity=9.70
    )
    np.testing.assert_array_equal(r.statistic, expected)


def test_postprocess_is_applied():
    walk = gait_walk(np.random.default_rng(4))
    raw = detect_stance(walk, "shoe")
    r = detect_stance(walk, "shoe", postprocess=min_stance(1.0))
    np.testing.assert_array_equal(r.statistic, raw.statistic)
    assert r.n_phases == 0 and raw.n_phases == 5


def test_no_stance_is_returned_not_raised():
    walk = gait_walk(np.random.default_rng(5))
    r = detect_stance(walk, "ared", threshold=1e-9)
    assert r.n_phases == 0 and r.fraction == 0.0


def test_bad_detector_names_and_short_walks(tmp_path):
    walk = gait_walk(np.random.default_rng(6))
    with pytest.raises(PdrError, match="unknown detector 'glrt'"):
        detect_stance(walk, "glrt")
    with pytest.raises(PdrError, match="ONNX stance model not found"):
        detect_stance(walk, "/nonexistent/model.onnx")
    with pytest.raises(PdrError, match="unknown window mode"):
        detect_stance(walk, "shoe", window_mode="blocks")
    with pytest.raises(PdrError, match="too short"):
        detect_stance(walk.select(slice(0, 1)), "shoe")
    with pytest.raises(PdrError, match="fewer than the window"):
        detect_stance(walk.select(slice(0, 3)), "shoe")
    (tmp_path / "m.onnx").write_bytes(b"")
    with pytest.raises(PdrError, match="classical detectors only"):
        detect_stance(walk, str(tmp_path / "m.onnx"), window=5)
    with pytest.raises(PdrError, match="finite"):
        detect_stance(walk, "shoe", threshold=float("nan"))
    assert DETECTORS == ("shoe", "ared", "amvd", "mbgtd", "learned")


def test_tune_threshold_separates_rest_from_motion():
    rng = np.random.default_rng(7)
    walks = [gait_walk(rng), gait_walk(rng, n_steps=3)]
    choice = tune_threshold(walks, "amvd")
    assert choice.mean_f1 > 0.9
    f1 = [np.mean(detect_stance(w, "amvd", threshold=choice.threshold).stance == w.stance)
          for w in walks]  # fmt: skip
    assert min(f1) > 0.9
    unlabelled = dataclasses.replace(walks[0], stance=None)
    with pytest.raises(PdrError, match="needs stance labels"):
        tune_threshold([unlabelled], "amvd")


def test_learned_detector():
    path = model_path("stance_detector.onnx")
    if not path.is_file():
        pytest.skip(f"the shipped learned stance model {path} is not there yet")
    walk = gait_walk(np.random.default_rng(8), k=4)
    r = detect_stance(walk, "learned")
    assert r.statistic is None and r.p_stance.shape == (walk.n_samples,)
    assert ((r.p_stance >= 0) & (r.p_stance <= 1)).all()
    np.testing.assert_array_equal(r.stance, r.p_stance >= r.threshold)
    r2 = detect_stance(walk, str(path), threshold=0.3)
    np.testing.assert_allclose(r2.p_stance, r.p_stance)
    np.testing.assert_array_equal(r2.stance, r.p_stance >= 0.3)
    # the smoother config's learned threshold: a learned detector takes it, an explicit
    # threshold wins over it, a classical detector ignores it (a probability is no statistic)
    r3 = detect_stance(walk, "learned", learned_threshold=0.3)
    assert r3.threshold == 0.3 and np.array_equal(r3.stance, r2.stance)
    assert detect_stance(walk, "learned", threshold=0.9, learned_threshold=0.3).threshold == 0.9
    shoe = detect_stance(walk, "shoe", learned_threshold=0.3)
    assert shoe.threshold == classical_config("shoe").threshold
    np.testing.assert_array_equal(shoe.stance, detect_stance(walk, "shoe").stance)


def test_stance_mask_cuts_weights_above_one_half():
    w = np.array([0.0, 0.5, 0.51, 1.0])
    np.testing.assert_array_equal(stance_mask(w), [False, False, True, True])
    np.testing.assert_array_equal(stance_mask(w > 0.5), stance_mask(w))  # a 0/1 mask stays


def _decimated(walk, step):
    """The walk at every ``step``-th sample (a slower sensor on the same motion)."""
    fields = ("t", "gyr", "acc", "stance", "ref_p", "ref_q", "bias_g", "bias_a")
    return dataclasses.replace(
        walk, **{f: getattr(walk, f)[::step] for f in fields if getattr(walk, f) is not None}
    )


def test_learned_detector_takes_any_rate_with_a_note():
    from pdr.sim import simulate_preset

    walk = simulate_preset("straight", duration=6.0, seed=1, rate=200.0, array="single")
    slow = _decimated(walk, 2)  # 100 Hz
    with pytest.warns(UserWarning, match=r"sampled at 100 Hz, the stance model at 200 Hz"):
        r = detect_stance(slow, "learned")
    assert r.p_stance.shape == (slow.n_samples,) and np.isfinite(r.p_stance).all()
    np.testing.assert_array_equal(r.stance, r.p_stance >= r.threshold)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # at the model's rate: no resampling, no note
        detect_stance(walk, "learned")


def test_learned_detector_f1_is_the_same_from_60_to_1000_hz():
    # the same path and seed at each rate (60 Hz: every other sample of 120 Hz); F1 against
    # the simulator's stance on a common 100 Hz grid of times
    from pdr.sim import simulate_preset

    grid = np.arange(0.5, 9.5, 0.01)
    f1 = []
    for rate, step in ((120.0, 2), (100.0, 1), (200.0, 1), (400.0, 1), (1000.0, 1)):
        walk = simulate_preset("random", duration=10.0, seed=2, rate=rate, array="single")
        walk = _decimated(walk, step)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            stance = detect_stance(walk, "learned").stance
        at = np.clip(np.searchsorted(walk.t, grid), 0, walk.n_samples - 1)
        det, true = stance[at], walk.stance[at]
        f1.append(2 * (det & true).sum() / (det.sum() + true.sum()))
    assert min(f1) > 0.9 and max(f1) - min(f1) < 0.03, f1
