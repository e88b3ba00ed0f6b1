"""The MAP smoother of Kortier et al., in torch.

The whole walk is one weighted nonlinear least-squares
problem over every sample's body state and every sensor's biases, solved by Levenberg-Marquardt
on the block-tridiagonal normal equations (analytic and autograd Jacobians), batched over walks.

Layout: :mod:`~pdr.smooth.state` (state, tangent layout, ⊕), :mod:`~pdr.smooth.factors`
(residuals), :mod:`~pdr.smooth.problem` (Jacobians, assembly, :func:`check_jacobians` for a
new factor), :mod:`~pdr.smooth.blocktri` (linear algebra), :mod:`~pdr.smooth.solver` (LM),
:mod:`~pdr.smooth.uncertainty` (marginals), :mod:`~pdr.smooth.api` (walks in, trajectories
out), :mod:`~pdr.smooth.implicit` (the optimum's gradient in the stance weights),
:mod:`~pdr.smooth.device` (device helpers).
"""

from pdr.extras import require

require("torch", "pdr.smooth (the smoother)")

from pdr.smooth.api import (  # noqa: E402
    SmootherOutput,
    SmoothResult,
    initial_state,
    smooth,
    smooth_batch,
)
from pdr.smooth.config import SmootherConfig  # noqa: E402
from pdr.smooth.problem import JacobianCheck, check_jacobians  # noqa: E402
from pdr.smooth.solver import IterationInfo, Status  # noqa: E402
from pdr.smooth.state import SmootherState  # noqa: E402

__all__ = [
    "IterationInfo",
    "JacobianCheck",
    "SmoothResult",
    "SmootherConfig",
    "SmootherOutput",
    "SmootherState",
    "Status",
    "check_jacobians",
    "initial_state",
    "smooth",
    "smooth_batch",
]
