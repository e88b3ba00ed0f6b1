import numpy as np
import pytest

from pdr.detect.postprocess import chain, close_gaps, min_stance, run_durations, runs

T = np.arange(20) * 0.01  # 100 Hz


def mask(s):
    return np.array([c == "1" for c in s])


def test_runs_and_durations():
    m = mask("11000111101")
    starts, stops = runs(m)
    np.testing.assert_array_equal(starts, [0, 5, 10])
    np.testing.assert_array_equal(stops, [2, 9, 11])
    np.testing.assert_allclose(run_durations(T[:11], starts, stops), [0.02, 0.04, 0.01])
    assert [len(x) for x in runs(np.zeros(5, bool))] == [0, 0]


def test_durations_use_the_actual_timestamps():
    t = np.array([0.0, 0.01, 0.05, 0.06, 0.07])  # a 40 ms hole after sample 1
    np.testing.assert_allclose(run_durations(t, np.array([0, 2]), np.array([2, 5])), [0.05, 0.03])


def test_min_stance_drops_short_runs_only():
    m = mask("11100011111000001000")
    out = min_stance(0.04)(T, m)
    np.testing.assert_array_equal(out, mask("00000011111000000000"))
    np.testing.assert_array_equal(min_stance(0.0)(T, m), m)


def test_close_gaps_fills_inner_short_gaps_only():
    m = mask("00111011000001100000")
    out = close_gaps(0.02)(T, m)
    np.testing.assert_array_equal(out, mask("00111111000001100000"))
    out = close_gaps(0.06)(T, m)
    np.testing.assert_array_equal(out, mask("00111111111111100000"))


def test_chain_applies_left_to_right():
    m = mask("11101110000000000000")
    a = chain(close_gaps(0.02), min_stance(0.05))(T, m)
    b = chain(min_stance(0.05), close_gaps(0.02))(T, m)
    np.testing.assert_array_equal(a, mask("11111110000000000000"))
    np.testing.assert_array_equal(b, np.zeros(20, bool))
    np.testing.assert_array_equal(chain()(T, m), m)


def test_steps_do_not_change_their_input():
    m = mask("11101110000000000000")
    before = m.copy()
    close_gaps(0.02)(T, m)
    min_stance(0.05)(T, m)
    np.testing.assert_array_equal(m, before)


def test_negative_durations_are_refused():
    with pytest.raises(ValueError, match="min_stance"):
        min_stance(-0.1)
    with pytest.raises(ValueError, match="close_gaps"):
        close_gaps(-1)
