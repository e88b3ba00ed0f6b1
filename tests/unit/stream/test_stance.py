import numpy as np
import pytest

from pdr.detect.registry import detect_stance
from pdr.errors import PdrError
from pdr.stream.sources import Samples
from pdr.stream.stance import ClassicalStance, LabelStance, LearnedStance


def streamed(provider, walk, chunk):
    """The provider's weights of every sample, pushed ``chunk`` samples at a time."""
    out, pushed = [], 0
    for i in range(0, walk.n_samples, chunk):
        sl = slice(i, i + chunk)
        out.append(provider.push(Samples(walk.t[sl], walk.gyr[sl], walk.acc[sl], None,
                                         walk.t[sl])))  # fmt: skip
        pushed += len(walk.t[sl])
        assert sum(map(len, out)) <= pushed  # never a weight before its sample
    out.append(provider.flush())
    return np.concatenate(out)


@pytest.mark.parametrize("detector", ["shoe", "ared", "amvd", "mbgtd"])
@pytest.mark.parametrize("chunk", [1, 13])
def test_classical_stance_streamed_equals_the_whole_walk_detector(sim_walk, detector, chunk):
    walk, _ = sim_walk
    provider = ClassicalStance(detector, walk.array, walk.rate)
    w = provider.window
    assert provider.lookahead_s == pytest.approx((w - 1 - w // 2) / walk.rate)
    np.testing.assert_array_equal(streamed(provider, walk, chunk),
                                  detect_stance(walk, detector).stance)  # fmt: skip


def test_classical_stance_decides_once_its_half_window_is_in(sim_walk):
    walk, _ = sim_walk
    provider = ClassicalStance("amvd", walk.array, walk.rate)
    ahead = provider.window - 1 - provider.window // 2
    sizes = [len(provider.push(Samples(walk.t[i : i + 1], walk.gyr[i : i + 1],
                                       walk.acc[i : i + 1], None, walk.t[i : i + 1])))
             for i in range(100)]  # fmt: skip
    assert sum(sizes) == 100 - ahead and sizes[-1] == 1


@pytest.mark.parametrize("chunk", [1, 64])
def test_learned_stance_streamed_equals_the_whole_walk_detector(sim_walk, chunk):
    walk, _ = sim_walk
    ref = detect_stance(walk, "learned")
    provider = LearnedStance("learned", walk.array, walk.rate)
    assert provider.threshold == ref.threshold and provider.lookahead_s > 0
    np.testing.assert_array_equal(streamed(provider, walk, chunk), ref.stance)
    soft = LearnedStance("learned", walk.array, walk.rate, soft=True)
    np.testing.assert_allclose(streamed(soft, walk, chunk), ref.p_stance, atol=1e-6)


def test_labels_come_out_at_once_and_their_absence_is_an_error(sim_walk):
    walk, _ = sim_walk
    labels = LabelStance("w")
    s = Samples(walk.t[:5], walk.gyr[:5], walk.acc[:5], walk.stance[:5].astype(float), walk.t[:5])
    np.testing.assert_array_equal(labels.push(s), walk.stance[:5])
    with pytest.raises(PdrError, match="w has no stance column"):
        labels.push(Samples(s.t, s.gyr, s.acc, None, s.arrival))
