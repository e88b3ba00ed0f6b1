import numpy as np
import pytest

from pdr.detect.scores import (
    PYSHOE_TRAIN,
    PYSHOE_VALIDATION,
    PYSHOE_WALKS,
    best_threshold,
    f1_curve,
    score_stance,
)

T = np.arange(20) * 0.01


def mask(s):
    return np.array([c == "1" for c in s])


def test_per_sample_scores():
    pred = mask("01111000001110000000")
    lab = mask("11110000011110000000")
    s = score_stance(T, pred, lab)
    tp, fp, fn = 6, 1, 2
    assert s.precision == pytest.approx(tp / (tp + fp))
    assert s.recall == pytest.approx(tp / (tp + fn))
    assert s.f1 == pytest.approx(2 * tp / (2 * tp + fp + fn))
    # onsets: +0.01 and +0.01 s; offsets: +0.01 and 0 s
    assert s.onset_error_s == pytest.approx(0.01)
    assert s.offset_error_s == pytest.approx(0.005)
    assert (s.n_label_phases, s.n_pred_phases, s.n_missed_phases) == (2, 2, 0)


def test_timing_matches_the_most_overlapping_phase_and_counts_misses():
    pred = mask("01000111110000000000")
    lab = mask("01111111100000001110")
    s = score_stance(T, pred, lab)
    assert s.onset_error_s == pytest.approx(0.04)  # phase 5..9 overlaps most (4 samples)
    assert s.offset_error_s == pytest.approx(0.01)
    assert s.n_missed_phases == 1


def test_empty_conventions():
    none = np.zeros(20, bool)
    s = score_stance(T, none, none)
    assert (s.precision, s.recall, s.f1) == (1.0, 1.0, 1.0) and np.isnan(s.onset_error_s)
    s = score_stance(T, none, mask("0111" + "0" * 16))
    assert (s.precision, s.recall, s.f1) == (0.0, 0.0, 0.0) and s.n_missed_phases == 1
    with pytest.raises(ValueError, match="lengths differ"):
        score_stance(T, none[:5], none)


def test_f1_curve_equals_scoring_each_threshold():
    rng = np.random.default_rng(0)
    stats = [rng.lognormal(size=50), rng.lognormal(size=80)]
    stats[1][[3, 7]] = np.nan
    labels = [s < 1.2 for s in stats]
    labels[1] ^= rng.random(80) < 0.2
    grid = np.geomspace(0.1, 10, 25)
    curve = f1_curve(stats, labels, grid)
    for g, c in zip(grid, curve, strict=True):
        direct = np.mean([score_stance(np.arange(len(s)), s < g, lab).f1
                          for s, lab in zip(stats, labels, strict=True)])  # fmt: skip
        assert c == pytest.approx(direct)
    probs = [1 / (1 + s) for s in stats]
    for g, c in zip(grid / 10, f1_curve(probs, labels, grid / 10, stance_below=False),
                    strict=True):  # fmt: skip
        direct = np.mean([score_stance(np.arange(len(p)), p >= g, lab).f1
                          for p, lab in zip(probs, labels, strict=True)])  # fmt: skip
        assert c == pytest.approx(direct)


def test_best_threshold_finds_the_separating_value():
    rng = np.random.default_rng(1)
    stats = [np.concatenate([rng.uniform(0.1, 1, 100), rng.uniform(5, 50, 100)])]
    labels = [np.arange(200) < 100]
    choice = best_threshold(stats, labels)
    assert 1.0 < choice.threshold <= 5.0 and choice.mean_f1 == 1.0
    assert choice.grid.shape == choice.f1.shape == (200,)
    with pytest.raises(ValueError, match="at least one"):
        best_threshold([], [])


def test_pyshoe_split(shared_data):
    names = sorted(p.name for p in (shared_data / "pyshoe_vicon").iterdir() if p.is_dir())
    assert list(PYSHOE_WALKS) == names
    assert list(PYSHOE_VALIDATION) == [names[i] for i in (0, 5, 10, 15, 20, 25, 30, 35)]
    assert sorted(PYSHOE_TRAIN + PYSHOE_VALIDATION) == names and len(PYSHOE_TRAIN) == 30


def test_crossval_folds_partition_the_training_walks_and_fold_2_is_the_inner_split():
    from pdr.detect.scores import PYSHOE_INNER_VALIDATION, crossval_fold

    folds = [crossval_fold(PYSHOE_TRAIN, i) for i in range(5)]
    assert sorted(n for f in folds for n in f) == sorted(PYSHOE_TRAIN)
    assert [len(f) for f in folds] == [6] * 5
    assert folds[2] == PYSHOE_INNER_VALIDATION
    assert crossval_fold(["c", "a", "b"], 0, folds=2) == ("a", "c")
    with pytest.raises(ValueError, match="fold 5"):
        crossval_fold(PYSHOE_TRAIN, 5)


def test_stride_recall_counts_strides_with_stance_nearby():
    from pdr.detect.scores import stride_recall

    t = np.arange(1000) / 100.0
    stance = np.zeros(1000, dtype=bool)
    stance[100:120] = stance[500:510] = True  # 1.00-1.19 s and 5.00-5.09 s
    # 1.25 s: 0.06 s after a stance sample; 1.35 s: 0.16 s; 5.0 s: in it; 7.0 s: none near
    assert stride_recall(t, stance, np.array([1.25, 1.35, 5.0, 7.0])) == (2, 4)
    assert stride_recall(t, stance, np.array([1.35]), tolerance=0.2) == (1, 1)
    assert stride_recall(t, np.zeros(1000, dtype=bool), np.array([1.0, 2.0])) == (0, 2)


def test_calibration_is_zero_when_the_stance_fraction_is_the_probability_and_one_when_wrong():
    from pdr.detect.scores import calibration

    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, 200_000)
    cal = calibration(
        [p[:1000], p[1000:]],
        [rng.uniform(0, 1, 1000) < p[:1000], rng.uniform(0, 1, p.size - 1000) < p[1000:]],
    )
    assert cal["ece"] < 0.01
    assert sum(b["count"] for b in cal["bins"]) == p.size and len(cal["bins"]) == 10
    assert calibration([np.ones(5)], [np.zeros(5, bool)])["ece"] == 1.0
    with pytest.raises(ValueError, match="differ in length"):
        calibration([np.ones(5)], [np.zeros(4, bool)])
