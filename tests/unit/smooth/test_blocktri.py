import pytest
import torch

from pdr.errors import ConfigError
from pdr.smooth import blocktri
from pdr.smooth.blocktri import (
    SubBlocks,
    blocktri_cholesky,
    blocktri_factor_solve,
    blocktri_inverse_diag,
    blocktri_solve,
    choose_method,
    cyclic_reduction_cholesky,
)

# Relative error bounds against the dense float64 reference; the test matrices have condition
# numbers of about 10, the measured errors are below 5e-16 (float64) and 2e-7 (float32).
TOL = {torch.float64: 1e-14, torch.float32: 2e-6}

SIZES = [(1, 3), (2, 4), (3, 1), (5, 8), (8, 2), (17, 5), (30, 8)]
METHODS = ["cr", "seq"]


def random_blocktri(b, num, n, dtype, seed=0):
    """Blocks of H = JᵀJ + I for a random block lower bidiagonal J (a chain of factors)."""
    gen = torch.Generator().manual_seed(seed)
    scale = n**-0.5
    j_diag = torch.randn(b, num, n, n, generator=gen, dtype=torch.float64) * scale
    j_sub = torch.randn(b, num - 1, n, n, generator=gen, dtype=torch.float64) * scale
    diag = j_diag.mT @ j_diag + torch.eye(n, dtype=torch.float64)
    diag[:, :-1] += j_sub.mT @ j_sub
    sub = j_diag[:, 1:].mT @ j_sub
    rhs = torch.randn(b, num, n, generator=gen, dtype=torch.float64)
    return diag.to(dtype), sub.to(dtype), rhs.to(dtype)


def dense(diag, sub):
    b, num, n = diag.shape[:3]
    h = diag.new_zeros(b, num * n, num * n)
    for k in range(num):
        h[:, k * n : (k + 1) * n, k * n : (k + 1) * n] = diag[:, k]
    for k in range(num - 1):
        h[:, (k + 1) * n : (k + 2) * n, k * n : (k + 1) * n] = sub[:, k]
        h[:, k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n] = sub[:, k].mT
    return h


def rel_err(a, ref):
    return (torch.linalg.vector_norm(a.double() - ref) / torch.linalg.vector_norm(ref)).item()


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize(("num", "n"), SIZES)
def test_solve_equals_dense_solve(num, n, dtype, method):
    diag, sub, rhs = random_blocktri(3, num, n, dtype, seed=num * 10 + n)
    x, ok = blocktri_solve(diag, sub, rhs, method)
    assert x.shape == (3, num, n) and x.dtype == dtype
    assert ok.tolist() == [True] * 3
    h = dense(diag.double(), sub.double())
    ref = torch.linalg.solve(h, rhs.double().reshape(3, num * n)).reshape(3, num, n)
    assert rel_err(x, ref) < TOL[dtype]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize(("num", "n"), SIZES)
def test_inverse_blocks_equal_dense_inverse(num, n, dtype, method):
    diag, sub, _ = random_blocktri(3, num, n, dtype, seed=num * 10 + n)
    inv_diag, inv_sub = blocktri_cholesky(diag, sub, method).inverse_blocks()
    ref = torch.linalg.inv(dense(diag.double(), sub.double())).reshape(3, num, n, num, n)
    idx = torch.arange(num)
    assert rel_err(inv_diag, ref[:, idx, :, idx].transpose(0, 1)) < TOL[dtype]
    if num > 1:
        assert rel_err(inv_sub, ref[:, idx[1:], :, idx[:-1]].transpose(0, 1)) < TOL[dtype]
    cov, ok = blocktri_inverse_diag(diag, sub, method)
    assert torch.equal(cov, inv_diag) and ok.all()


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(("num", "n"), [(1, 3), (17, 5), (30, 8)])
def test_marginal_variances_equal_dense_inverse(num, n, method):
    diag, sub, _ = random_blocktri(3, num, n, torch.float64, seed=num + n)
    diag[2, num // 2] = -torch.eye(n, dtype=torch.float64)  # walk 2 is not positive definite
    factor = blocktri_cholesky(diag, sub, method)
    var, part = factor.marginal_variances(slice(1, 3))
    ref = torch.linalg.inv(dense(diag[:2], sub[:2])).reshape(2, num, n, num, n)
    idx = torch.arange(num)
    cov = ref[:, idx, :, idx].transpose(0, 1)
    assert factor.ok.tolist() == [True, True, False]
    assert var.shape == (3, num, n) and part.shape == (3, num, 2, 2)
    assert rel_err(var[:2], cov.diagonal(dim1=-2, dim2=-1)) < TOL[torch.float64]
    assert rel_err(part[:2], cov[..., 1:3, 1:3]) < TOL[torch.float64]
    assert (var[2] == 0).all() and (part[2] == 0).all()


def test_sequential_factor_in_place_equals_the_copy():
    diag, sub, rhs = random_blocktri(2, 9, 4, torch.float64, seed=3)
    ref = blocktri_cholesky(diag, sub, "seq")
    d2, s2 = diag.clone(), sub.clone()
    inplace = blocktri_cholesky(d2, s2, "seq", overwrite=True)
    assert inplace.r.data_ptr() == d2.data_ptr() and inplace.sub.lead.data_ptr() == s2.data_ptr()
    assert torch.equal(s2, sub)  # the sub-diagonal blocks are never written
    assert torch.equal(inplace.solve(rhs), ref.solve(rhs))
    d3, s3 = diag.clone(), sub.clone()
    blocktri_cholesky(d3, s3, "cr", overwrite=True)
    assert torch.equal(d3, diag) and torch.equal(s3, sub)


def test_auto_method_follows_the_measurements():
    cpu, gpu, mps = torch.device("cpu"), torch.device("cuda"), torch.device("mps")
    assert choose_method("auto", cpu) == "seq"
    assert choose_method("auto", gpu) == "cr" and choose_method("auto", mps) == "cr"
    assert choose_method("cr", cpu) == "cr" and choose_method("seq", cpu) == "seq"
    with pytest.raises(ConfigError, match="seq runs on the CPU"):
        choose_method("seq", gpu)


@pytest.mark.parametrize("method", METHODS)
def test_ill_conditioned_solve_is_backward_stable(method):
    # A chain of relative factors r_k = A_k (x_{k+1} - x_k) leaves a constant offset unobserved
    # (like position and heading in the smoother); a tiny prior makes H just definite.
    gen = torch.Generator().manual_seed(1)
    b, num, n = 3, 30, 4
    a = torch.randn(b, num - 1, n, n, generator=gen, dtype=torch.float64)
    diag = 1e-8 * torch.eye(n, dtype=torch.float64).repeat(b, num, 1, 1)
    diag[:, :-1] += a.mT @ a
    diag[:, 1:] += a.mT @ a
    sub = -(a.mT @ a)
    rhs = torch.randn(b, num, n, generator=gen, dtype=torch.float64)
    h = dense(diag, sub)
    assert torch.linalg.cond(h).min() > 1e8
    x, ok = blocktri_solve(diag, sub, rhs, method)
    assert ok.all()
    residual = torch.einsum("bij,bj->bi", h, x.reshape(b, -1)) - rhs.reshape(b, -1)
    scale = torch.linalg.matrix_norm(h, 2) * torch.linalg.vector_norm(x.reshape(b, -1), dim=-1)
    assert (torch.linalg.vector_norm(residual, dim=-1) / scale).max() < 1e-15


@pytest.mark.parametrize("chunk", [1, 2, 3, 7])
@pytest.mark.parametrize("num", [12, 13, 30])
def test_cache_blocking_does_not_change_the_result(num, chunk):
    diag, sub, rhs = random_blocktri(3, num, 4, torch.float64, seed=num)
    whole = cyclic_reduction_cholesky(diag, sub, chunk=num)
    pieces = cyclic_reduction_cholesky(diag, sub, chunk=chunk)
    torch.testing.assert_close(pieces.solve(rhs), whole.solve(rhs), rtol=0, atol=1e-15)
    torch.testing.assert_close(pieces.inverse_diag(), whole.inverse_diag(), rtol=0, atol=1e-15)


@pytest.mark.parametrize("method", METHODS)
def test_factor_is_reusable_for_several_right_hand_sides(method):
    diag, sub, rhs = random_blocktri(3, 11, 4, torch.float64)
    factor = blocktri_cholesky(diag, sub, method)
    h = dense(diag, sub)
    for scale in (1.0, -3.0):
        x = factor.solve(scale * rhs)
        assert torch.allclose(
            torch.einsum("bij,bj->bi", h, x.reshape(3, -1)), scale * rhs.reshape(3, -1)
        )


@pytest.mark.parametrize("method", METHODS)
def test_not_positive_definite_walk_fails_without_nan(method):
    diag, sub, rhs = random_blocktri(6, 9, 3, torch.float64)
    diag[1, 6] = -torch.eye(3, dtype=torch.float64)  # indefinite
    diag[2, 0, 1, 1] = float("nan")
    sub[3, 4] *= 1e3  # blocks all PD, whole matrix indefinite
    sub[4, 7, 2, 0] = float("nan")
    sub[5, 0, 0, 1] = float("inf")
    x, ok = blocktri_solve(diag, sub, rhs, method)
    assert ok.tolist() == [True] + [False] * 5
    assert torch.isfinite(x).all() and (x[1:] == 0).all()
    cov, ok_cov = blocktri_inverse_diag(diag, sub, method)
    assert torch.equal(ok_cov, ok) and torch.isfinite(cov).all() and (cov[1:] == 0).all()
    ref = torch.linalg.solve(dense(diag[:1], sub[:1]), rhs[:1].reshape(1, -1))
    assert rel_err(x[:1], ref.reshape(x[:1].shape)) < TOL[torch.float64]


@pytest.mark.parametrize("method", METHODS)
def test_padded_nodes_solve_to_zero_and_leave_the_walk_unchanged(method):
    diag, sub, rhs = random_blocktri(2, 13, 4, torch.float64)
    diag[1, 9:] = torch.eye(4, dtype=torch.float64)
    sub[1, 8:] = 0.0
    rhs[1, 9:] = 0.0
    x, _ = blocktri_solve(diag, sub, rhs, method)
    alone, _ = blocktri_solve(diag[1:, :9], sub[1:, :8], rhs[1:, :9], method)
    assert (x[1, 9:] == 0).all()
    assert torch.allclose(x[1, :9], alone[0], rtol=0, atol=1e-13)


@pytest.mark.parametrize("method", METHODS)
def test_mismatched_shapes_raise(method):
    diag, sub, _ = random_blocktri(2, 5, 3, torch.float64)
    with pytest.raises(ValueError, match="do not match"):
        blocktri_cholesky(diag, sub[:, :3], method)


def structured_blocktri(b, num, m, rest, seed=0):
    """A random SPD H whose sub-diagonal blocks have the smoother's structure (SubBlocks)."""
    gen = torch.Generator().manual_seed(seed)
    n = m + rest
    diag, _, rhs = random_blocktri(b, num, n, torch.float64, seed=seed)
    lead = 0.3 * torch.randn(b, num - 1, m, m, generator=gen, dtype=torch.float64) / m
    diagonal = 0.3 * torch.randn(b, num - 1, rest, generator=gen, dtype=torch.float64)
    return diag, SubBlocks(lead, diagonal), rhs


def test_sub_blocks_expand_to_their_structure():
    _, sub, _ = structured_blocktri(2, 4, 3, 2)
    full = sub.dense()
    assert full.shape == (2, 3, 5, 5) and sub.n == 5
    assert torch.equal(full[..., :3, :3], sub.lead)
    assert torch.equal(full[..., 3:, 3:], torch.diag_embed(sub.diagonal))
    assert (full[..., :3, 3:] == 0).all() and (full[..., 3:, :3] == 0).all()
    plain = torch.ones(1, 2, 4, 4)
    assert SubBlocks.of(plain).dense() is plain and SubBlocks.of(sub) is sub


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(("num", "m", "rest"), [(1, 3, 2), (2, 2, 1), (9, 4, 3), (17, 3, 0)])
def test_structured_sub_blocks_equal_the_dense_ones(num, m, rest, method):
    diag, sub, rhs = structured_blocktri(3, num, m, rest, seed=num + m)
    full = sub.dense()
    h = dense(diag, full)
    assert torch.linalg.eigvalsh(h).min() > 0
    factor = blocktri_cholesky(diag, sub, method)
    ref = torch.linalg.solve(h, rhs.reshape(3, -1)).reshape(rhs.shape)
    assert rel_err(factor.solve(rhs), ref) < TOL[torch.float64]
    inv = torch.linalg.inv(h).reshape(3, num, m + rest, num, m + rest)
    idx = torch.arange(num)
    inv_diag, inv_sub = factor.inverse_blocks()
    assert rel_err(inv_diag, inv[:, idx, :, idx].transpose(0, 1)) < TOL[torch.float64]
    if num > 1:
        assert rel_err(inv_sub, inv[:, idx[1:], :, idx[:-1]].transpose(0, 1)) < TOL[torch.float64]
    var, _ = factor.marginal_variances(slice(0, 1))
    torch.testing.assert_close(var, inv_diag.diagonal(dim1=-2, dim2=-1), rtol=1e-13, atol=0)


@pytest.mark.parametrize("method", METHODS)
def test_structured_sub_blocks_of_the_wrong_shape_raise(method):
    diag, sub, _ = structured_blocktri(2, 5, 3, 2)
    with pytest.raises(ValueError, match="do not match"):
        blocktri_cholesky(diag, SubBlocks(sub.lead, sub.diagonal[..., :1]), method)


@pytest.mark.parametrize("coupling", ["trsm", "trtri"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("method", METHODS)
def test_factor_solve_equals_the_dense_solve_on_both_coupling_paths(
    method, dtype, coupling, monkeypatch
):
    """The fused factor-and-solve (seq: forward substitution inside the factorization) and the
    two ways of forming E_k (trsm up to TRSM_MAX_N, trtri and products above it) solve H x = g;
    a walk that is not positive definite gives zeros, the factor solves other right-hand sides.
    """
    monkeypatch.setattr(blocktri, "TRSM_MAX_N", 64 if coupling == "trsm" else 0)
    diag, sub, rhs = structured_blocktri(3, 11, 4, 3, seed=5)
    diag, sub = diag.to(dtype), SubBlocks(sub.lead.to(dtype), sub.diagonal.to(dtype))
    rhs = rhs.to(dtype)
    diag[2, 6] = -torch.eye(7, dtype=dtype)  # indefinite
    h = dense(diag.double(), sub.dense().double())
    ref = torch.linalg.solve(h[:2], rhs[:2].double().reshape(2, -1)).reshape(2, 11, 7)
    factor, x = blocktri_factor_solve(diag.clone(), sub, rhs, method, overwrite=True)
    assert factor.ok.tolist() == [True, True, False]
    assert x.dtype == dtype and (x[2] == 0).all()
    assert rel_err(x[:2], ref) < TOL[dtype]
    again = factor.solve(2.0 * rhs)
    assert rel_err(again[:2], 2.0 * ref) < TOL[dtype]
