import sys

import numpy as np
import pytest
import scipy.linalg
import torch

from pdr.bench import peak_rss_since, reset_peak_rss, rss_mib
from pdr.bench.blocktri_bench import random_problem, to_banded, to_csc
from pdr.cli.main import main


def dense(diag, sub):
    num, n = diag.shape[:2]
    h = np.zeros((num * n, num * n))
    for k in range(num):
        h[k * n : (k + 1) * n, k * n : (k + 1) * n] = diag[k]
    for k in range(num - 1):
        h[(k + 1) * n : (k + 2) * n, k * n : (k + 1) * n] = sub[k]
        h[k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n] = sub[k].T
    return h


def test_random_problem_is_spd_and_both_baselines_hold_the_same_matrix():
    diag, sub, rhs = random_problem(2, 6, 3, torch.float64, torch.Generator().manual_seed(0))
    assert diag.shape == (2, 6, 3, 3) and sub.shape == (2, 5, 3, 3) and rhs.shape == (2, 6, 3)
    h = dense(diag[1].numpy(), sub[1].numpy())
    assert np.linalg.eigvalsh(h).min() > 0
    np.testing.assert_array_equal(to_csc(diag[1], sub[1]).toarray(), h)
    g = rhs[1].reshape(-1).numpy()
    x = scipy.linalg.solveh_banded(to_banded(diag[1], sub[1]), g)
    np.testing.assert_allclose(x, np.linalg.solve(h, g), rtol=0, atol=1e-14)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--threads", "0"], "--threads must be at least 1"),
        (["--device", "nonsense"], "--device 'nonsense'"),
    ],
)
def test_bad_options_are_user_errors(argv, message, capsys):
    assert main(["bench", *argv]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_peak_resident_size_sees_a_new_allocation():
    base = reset_peak_rss()
    assert base > 0 and rss_mib("VmRSS") > 0
    block = np.ones(64 * 2**20 // 8)  # 64 MiB, touched
    assert peak_rss_since(base) >= 60
    del block
    with pytest.raises(OSError, match="no VmNothing"):
        rss_mib("VmNothing")
