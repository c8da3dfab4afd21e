r"""The LP relaxation and the iterated weighted :math:`\ell_1` heuristic: shared types.

The selection problem over ``k`` candidate columns (zero columns already dropped) is

.. math::

    \max_{t,\,x}\ t \quad \text{s.t.}\quad t\,\mathbf 1 \le A x,\quad
    \mathbf 1^T x = S,\quad x \in \{0,1\}^k,\quad
    x_i + x_j \le 1\ \ \forall (i,j) \in P,

with ``A`` of shape ``(m, k)`` and ``P`` the conflict pairs (guards closer than the
minimum separation). The relaxation replaces ``x in {0,1}^k`` by ``0 <= x <= 1`` and
``1'x = S`` by ``1'x <= S`` -- still an upper bound of the Boolean problem over *all*
``n`` candidates, because the dropped columns are zero (see :mod:`planner.solve`). Its
optimal value ``t*`` is the reported ``upper_bound``.

The heuristic (Boyd's EE364b slides, cvxpy's parade-route example, the report's
Sec. II-C) then solves, for ``w^{(0)} = 0``,

.. math::

    x^{(l)} = \arg\max_{t,\,x}\ t - w^{(l)T} x \quad\text{(same constraints, relaxed,
    } \mathbf 1^T x = S\text{)}, \qquad
    w^{(l+1)}_i = \frac{\alpha_{\mathrm{eff}}}{\tau + x^{(l)}_i},

until ``x^{(l)}`` is Boolean (every entry within ``boolean_tol`` of 0 or 1), ``x``
stops changing, or ``max_iterations`` solves were made. The first solve (``w = 0``)
is the LP relaxation itself and counts as iteration 1.

**Scale-aware weighting.** The report takes :math:`\alpha = 1`. That is not scale
invariant: the penalty :math:`w^T x \approx \alpha S` of a Boolean point competes with
``t``, which is at most :math:`t^\star` (often well below 1 with coverage values in
``[0, 1]``). When :math:`\alpha S \gg t^\star` moving mass between columns is decided by
the weights alone and the heuristic happily leaves route points uncovered (``t = 0``).
With ``scale_alpha=True`` (the default) the weight uses

.. math::

    \alpha_{\mathrm{eff}} = \alpha \, \frac{t^\star}{S},

the LP value shared per robot, so the penalty of a Boolean point is about
:math:`\alpha t^\star` -- comparable with the objective for any scaling of ``A``
(scaling ``A`` by ``c`` scales :math:`t^\star` and :math:`\alpha_{\mathrm{eff}}` by ``c``
and leaves every iterate unchanged). ``scale_alpha=False`` runs the report's literal
:math:`\alpha` (the benchmark's "plain l1"). When :math:`t^\star = 0` (a route point no
candidate sees) the scale falls back to :math:`\max A / S`.

**Stalls.** Symmetric fractional points (two equally good candidates at 1/2 each) can
be fixed points of the reweighting: the iterate stops changing without being Boolean.
With ``scale_alpha`` the weight is then multiplied by 4 and the loop goes on (a
continuation towards Boolean); with the literal :math:`\alpha` the loop stops there, as
further iterations of the report's method would repeat the same iterate. Boolean
recovery (:mod:`planner.rounding`) handles whatever is left fractional.

**Separation** is enforced lazily by the HiGHS backend (pairs violated by the current
iterate are added as rows and the LP re-solved, so the final LP is exact) and by all
pairs at once in the cvxpy backend; both give the same LP value.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from planner.errors import PlannerInputError
from planner.separation import ConflictGraph

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class L1Options:
    """Parameters of the iterated weighted l1 heuristic.

    Parameters
    ----------
    alpha
        Weight numerator; relative to :math:`t^\\star / S` when ``scale_alpha``.
    tau
        Weight offset :math:`\\tau > 0` (the report: ``1e-4``).
    max_iterations
        Cap on solves, the LP relaxation included (``>= 1``).
    scale_alpha
        Use :math:`\\alpha_{\\mathrm{eff}} = \\alpha t^\\star / S` (default) or the literal
        :math:`\\alpha` (the report).
    boolean_tol
        An iterate is Boolean when every entry is within this of 0 or 1.
    time_limit_s
        Wall-clock limit passed to the LP solver for each solve.
    """

    alpha: float = 1.0
    tau: float = 1e-4
    max_iterations: int = 10
    scale_alpha: bool = True
    boolean_tol: float = 1e-6
    time_limit_s: float = 30.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise PlannerInputError("alpha", f"must be finite and > 0, got {self.alpha}")
        if not (np.isfinite(self.tau) and self.tau > 0):
            raise PlannerInputError("tau", f"must be finite and > 0, got {self.tau}")
        if self.max_iterations < 1:
            raise PlannerInputError("max_iterations", f"must be >= 1, got {self.max_iterations}")
        if not (0 < self.boolean_tol < 0.5):
            raise PlannerInputError("boolean_tol", f"must be in (0, 0.5), got {self.boolean_tol}")
        if not (self.time_limit_s > 0):
            raise PlannerInputError("time_limit_s", f"must be > 0, got {self.time_limit_s}")


@dataclass(frozen=True, eq=False)
class L1Result:
    """Outcome of the LP relaxation and the l1 iterations over ``k`` columns.

    Attributes
    ----------
    x
        Last iterate, shape ``(k,)``, in ``[0, 1]``.
    x_lp
        LP relaxation solution, shape ``(k,)``.
    upper_bound
        LP relaxation value :math:`t^\\star` (separation included).
    iterations
        Number of weighted solves made, the LP included.
    boolean
        Whether ``x`` is Boolean (within ``boolean_tol``).
    alpha_effective
        The :math:`\\alpha` actually used in the weights.
    lp_solves
        Solver calls, re-solves after adding separation rows included.
    separation_rows
        Separation rows in the final model (all pairs for cvxpy, the lazy ones for HiGHS).
    seconds
        Wall-clock time of the whole loop.
    """

    x: FloatArray
    x_lp: FloatArray
    upper_bound: float
    iterations: int
    boolean: bool
    alpha_effective: float
    lp_solves: int
    separation_rows: int
    seconds: float


class L1Backend(Protocol):
    """A solver of the LP relaxation plus the l1 iterations (``backend=`` in ``solve``)."""

    def __call__(
        self,
        A: FloatArray,
        robots: int,
        graph: ConflictGraph,
        options: L1Options,
        *,
        equality: bool = True,
    ) -> L1Result:
        """Run on ``A`` (``(m, k)``, no zero column) with conflicts ``graph`` over ``k``;
        ``equality`` selects ``1'x = S`` (else ``<= S``) for the weighted iterations."""
        ...


def effective_alpha(options: L1Options, t_lp: float, robots: int, a_max: float) -> float:
    """:math:`\\alpha_{\\mathrm{eff}}`: literal, or :math:`\\alpha \\max(t^\\star, \\cdot) / S`."""
    if not options.scale_alpha:
        return options.alpha
    scale = t_lp if t_lp > 1e-9 * max(a_max, 1e-300) else a_max
    return options.alpha * max(scale, 1e-12) / robots


def weights(x: FloatArray, alpha_eff: float, tau: float) -> FloatArray:
    """:math:`w_i = \\alpha_{\\mathrm{eff}} / (\\tau + x_i)` with ``x`` clipped to ``[0, 1]``."""
    out: FloatArray = alpha_eff / (tau + np.clip(x, 0.0, 1.0))
    return out


def is_boolean(x: FloatArray, tol: float) -> bool:
    """Whether every entry of ``x`` is within ``tol`` of 0 or 1."""
    return bool(np.all(np.minimum(np.abs(x), np.abs(1.0 - x)) <= tol))


# A stalled non-Boolean iterate multiplies the effective alpha by this (scale_alpha only).
STALL_GROWTH = 4.0


def reweight(
    solve_weighted: Callable[[FloatArray], FloatArray],
    x_lp: FloatArray,
    alpha_eff: float,
    options: L1Options,
    tol: float,
) -> tuple[FloatArray, int, bool, float]:
    r"""The iterated weighted l1 loop, the same for every backend.

    Starting from the LP relaxation's ``x_lp`` (iteration 1), solve
    :math:`\max t - w^T x` with :math:`w_i = \alpha_{\mathrm{eff}} / (\tau + x_i)` until
    ``x`` is Boolean within ``tol`` or ``options.max_iterations`` is reached. A stalled
    non-Boolean iterate multiplies :math:`\alpha_{\mathrm{eff}}` by :data:`STALL_GROWTH`
    (``scale_alpha``) or ends the loop (the report's literal alpha).

    Parameters
    ----------
    solve_weighted
        Solves the weighted problem for ``(k,)`` weights, returns the ``(k,)`` iterate.
    x_lp
        ``(k,)`` LP relaxation solution.
    alpha_eff
        Starting weight scale (:func:`effective_alpha`).
    options
        Iteration cap, ``tau``, ``scale_alpha``.
    tol
        Booleanity and stall tolerance.

    Returns
    -------
    x, iterations, boolean, alpha_eff
        The last iterate, iterations counted with the LP, whether it is Boolean, the final
        weight scale.
    """
    x = x_lp
    iterations = 1
    boolean = is_boolean(x, tol)
    while not boolean and iterations < options.max_iterations:
        x_new = solve_weighted(weights(x, alpha_eff, options.tau))
        iterations += 1
        boolean = is_boolean(x_new, tol)
        stalled = bool(np.max(np.abs(x_new - x)) <= tol)
        x = x_new
        if stalled and not boolean:
            if not options.scale_alpha:
                break
            alpha_eff *= STALL_GROWTH
    return x, iterations, boolean, alpha_eff
