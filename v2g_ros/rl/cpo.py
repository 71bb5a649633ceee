"""The constrained trust-region step of one agent (CPO; paper Appendix A, last two equations).

With the policy parameters theta_k, the reward-surrogate gradient g, the cost-surrogate gradient b,
the constraint value c = J_C(pi_k) - d and the KL Hessian (Fisher matrix) H, one step x = theta - theta_k
solves the linear-quadratic problem (Achiam et al. 2017, eq. 11; paper Appendix A)

    maximise  g^T x   subject to   c + b^T x <= 0,   1/2 x^T H x <= delta.

H is only available through Fisher-vector products, so H^-1 g and H^-1 b come from conjugate
gradient. With q = g^T H^-1 g, r = g^T H^-1 b, s = b^T H^-1 b the Lagrangian
L = -g^T x + nu (c + b^T x) + lambda (1/2 x^T H x - delta) is minimised by

    x*(lambda, nu) = H^-1 (g - nu b) / lambda,

and the dual (Achiam et al. 2017, Appendix 10.2, rewritten here for the *maximisation* form: their
theorem minimises g^T x, which flips the sign of r) is

    D(lambda, nu) = -(q - 2 nu r + nu^2 s) / (2 lambda) + nu c - lambda delta.

For fixed lambda the best nu is nu*(lambda) = max(0, (r + lambda c) / s). Substituting gives the two
branches of the concave one-dimensional dual, with A = q - r^2/s >= 0 and B = 2 delta - c^2/s:

    f_a(lambda) = -(A / lambda + B lambda) / 2 + r c / s     where r + lambda c > 0 (nu* > 0)
    f_b(lambda) = -(q / lambda + 2 delta lambda) / 2         where r + lambda c <= 0 (nu* = 0)

maximised on their own lambda intervals at the projections of sqrt(A/B) and sqrt(q / (2 delta));
the better of the two is the dual optimum. The cases:

- b ~ 0: the constraint does not depend on the step (to first order): plain TRPO step
  x = sqrt(2 delta / q) H^-1 g.
- c < 0 and B < 0: every point of the trust region satisfies the linearised constraint
  (c + sqrt(2 delta s) < 0): plain TRPO step.
- c > 0 and B < 0: no point of the trust region satisfies it: recovery step
  x = -sqrt(2 delta / s) H^-1 b, the minimiser of b^T x on the KL ball.
- otherwise the dual above; nu* = 0 means the TRPO step already satisfies the constraint
  ("inactive"), nu* > 0 means the step lies on the constraint boundary ("active").
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Callable

import torch

FisherVectorProduct = Callable[[torch.Tensor], torch.Tensor]


class CPOCase(enum.IntEnum):
    """Which branch of the closed-form solution produced the step (logged as counts per iteration)."""

    NONFINITE = 0  # conjugate gradient or the dual produced NaN/inf: no step
    B_ZERO = 1  # cost gradient ~ 0: TRPO step
    WHOLE_REGION_FEASIBLE = 2  # c < 0 and the whole trust region satisfies the constraint: TRPO step
    CONSTRAINT_INACTIVE = 3  # dual optimum has nu = 0: the TRPO step is feasible
    CONSTRAINT_ACTIVE = 4  # dual optimum has nu > 0: step on the constraint boundary
    INFEASIBLE_RECOVERY = 5  # no feasible point in the trust region: minimise the cost


@dataclass(frozen=True)
class CGResult:
    solution: torch.Tensor
    iterations: int
    residual_norm: float
    finite: bool


@dataclass(frozen=True)
class CPOStep:
    direction: torch.Tensor  # x, the full step theta_new - theta_old before the line search
    case: CPOCase
    lagrange_lambda: float
    lagrange_nu: float
    predicted_reward_gain: float  # g^T x
    predicted_constraint: float  # c + b^T x
    rescaled: bool = False  # the closed form overshot the KL ball (inexact CG) and was scaled back


def damped(fvp: FisherVectorProduct, damping: float) -> FisherVectorProduct:
    """(H + damping I) v: the Tikhonov damping that keeps CG stable when the sampled H is near-singular."""
    return lambda v: fvp(v) + damping * v


def conjugate_gradient(
    fvp: FisherVectorProduct, rhs: torch.Tensor, n_iterations: int = 10, residual_tol: float = 1e-10
) -> CGResult:
    """Approximate H^-1 rhs for SPD H given through v -> H v (Hestenes-Stiefel CG, no explicit H).

    rhs is a vector (P,) or a matrix (P, m) of m independent right-hand sides; a matrix runs the m
    CG recursions side by side with one product H V per iteration (then fvp must accept (P, m)),
    each column exactly as its own CG. A column stops when its squared residual is below
    residual_tol. Non-finite or non-positive curvature (a poisoned Fisher product) is reported
    through `finite` instead of raising, so the caller can skip the update.
    """
    is_matrix = rhs.ndim == 2
    rhs_matrix = rhs if is_matrix else rhs[:, None]

    def product(v: torch.Tensor) -> torch.Tensor:
        return fvp(v) if is_matrix else fvp(v[:, 0])[:, None]

    x = torch.zeros_like(rhs_matrix)
    residual = rhs_matrix.clone()
    direction = rhs_matrix.clone()
    residual_sq = (residual * residual).sum(0)
    active = residual_sq >= residual_tol
    iterations = 0

    def result(finite: bool) -> CGResult:
        solution = x if is_matrix else x[:, 0]
        norm = float(residual_sq.clamp(min=0.0).max().sqrt())
        return CGResult(solution, iterations, norm, finite and bool(torch.isfinite(x).all()) and math.isfinite(norm))

    while iterations < n_iterations and bool(active.any()):
        h_direction = product(direction)
        curvature = (direction * h_direction).sum(0)
        if bool((active & ~(torch.isfinite(curvature) & (curvature > 0.0))).any()):
            return result(finite=False)
        alpha = torch.where(active, residual_sq / torch.where(active, curvature, 1.0), 0.0)
        x = x + alpha * direction
        residual = residual - alpha * h_direction
        new_residual_sq = (residual * residual).sum(0)
        beta = torch.where(active, new_residual_sq / torch.where(active, residual_sq, 1.0), 0.0)
        direction = torch.where(active, residual + beta * direction, direction)
        residual_sq = torch.where(active, new_residual_sq, residual_sq)
        active = active & (residual_sq >= residual_tol)
        iterations += 1
    return result(finite=True)


def _project(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


def solve_cpo_dual(
    q: float, r: float, s: float, c: float, max_kl: float, eps: float = 1e-12
) -> tuple[float, float]:
    """(lambda*, nu*) of the dual above; requires s > 0 and a feasible problem (not c > 0 with B < 0)."""
    a_coef = max(q - r * r / s, 0.0)
    b_coef = max(2.0 * max_kl - c * c / s, eps)
    infinity = math.inf
    # lambda intervals of the two branches: r + lambda c > 0 (branch a) or <= 0 (branch b)
    if c > 0.0:
        boundary = -r / c
        interval_a = (max(0.0, boundary), infinity)
        interval_b = (0.0, boundary) if boundary > 0.0 else None
    elif c < 0.0:
        boundary = -r / c
        interval_a = (0.0, boundary) if boundary > 0.0 else None
        interval_b = (max(0.0, boundary), infinity)
    else:
        interval_a = (0.0, infinity) if r > 0.0 else None
        interval_b = None if r > 0.0 else (0.0, infinity)

    def f_a(lam: float) -> float:
        return -0.5 * (a_coef / lam + b_coef * lam) + r * c / s

    def f_b(lam: float) -> float:
        return -0.5 * (q / lam + 2.0 * max_kl * lam)

    candidates: list[tuple[float, float]] = []
    if interval_a is not None:
        lam_a = max(_project(math.sqrt(a_coef / b_coef), *interval_a), eps)
        candidates.append((f_a(lam_a), lam_a))
    if interval_b is not None:
        lam_b = max(_project(math.sqrt(q / (2.0 * max_kl)), *interval_b), eps)
        candidates.append((f_b(lam_b), lam_b))
    _, lam_star = max(candidates)
    nu_star = max(0.0, (r + lam_star * c) / s)
    return lam_star, nu_star


def _closed_form_step(
    reward_grad: torch.Tensor,
    cost_grad: torch.Tensor,
    constraint_value: float,
    fvp: FisherVectorProduct,
    max_kl: float,
    cg_iterations: int = 10,
    cg_residual_tol: float = 1e-10,
    b_zero_tol: float = 1e-8,
) -> CPOStep:
    """The case analysis of the module docstring, before the trust-region safeguard of cpo_step."""
    g, b, c = reward_grad, cost_grad, float(constraint_value)
    zero = torch.zeros_like(g)
    if not (torch.isfinite(g).all() and torch.isfinite(b).all() and math.isfinite(c)):
        return CPOStep(zero, CPOCase.NONFINITE, math.nan, math.nan, 0.0, c)
    # H^-1 g and H^-1 b by two CG recursions sharing each Fisher product
    solved = conjugate_gradient(fvp, torch.stack([g, b], dim=1), cg_iterations, cg_residual_tol)
    if not solved.finite:
        return CPOStep(zero, CPOCase.NONFINITE, math.nan, math.nan, 0.0, c)
    h_inv_g, h_inv_b = solved.solution[:, 0], solved.solution[:, 1]
    q = float(g @ h_inv_g)

    def trpo(case: CPOCase) -> CPOStep:
        if q <= 0.0:  # zero reward gradient: nothing to gain, stay
            return CPOStep(zero, case, math.inf, 0.0, 0.0, c)
        lam = math.sqrt(q / (2.0 * max_kl))
        x = h_inv_g / lam
        return CPOStep(x, case, lam, 0.0, float(g @ x), c + float(b @ x))

    if float(b @ b) <= b_zero_tol:
        return trpo(CPOCase.B_ZERO)
    r = float(g @ h_inv_b)
    s = float(b @ h_inv_b)
    if s <= 0.0:
        return CPOStep(zero, CPOCase.NONFINITE, math.nan, math.nan, 0.0, c)
    b_coef = 2.0 * max_kl - c * c / s
    if c < 0.0 and b_coef < 0.0:
        return trpo(CPOCase.WHOLE_REGION_FEASIBLE)
    if c > 0.0 and b_coef < 0.0:
        x = -math.sqrt(2.0 * max_kl / s) * h_inv_b
        return CPOStep(x, CPOCase.INFEASIBLE_RECOVERY, math.nan, math.nan, float(g @ x), c + float(b @ x))
    if q <= 0.0:
        # no reward gradient: the best feasible step is the one that only repairs the constraint,
        # i.e. b^T x = -c with minimal KL if c > 0, and no step if already feasible
        if c <= 0.0:
            return CPOStep(zero, CPOCase.CONSTRAINT_INACTIVE, math.inf, 0.0, 0.0, c)
        x = -(c / s) * h_inv_b
        return CPOStep(x, CPOCase.CONSTRAINT_ACTIVE, math.inf, math.inf, 0.0, c + float(b @ x))
    lam, nu = solve_cpo_dual(q, r, s, c, max_kl)
    x = (h_inv_g - nu * h_inv_b) / lam
    if not (math.isfinite(lam) and math.isfinite(nu) and torch.isfinite(x).all()):
        return CPOStep(zero, CPOCase.NONFINITE, math.nan, math.nan, 0.0, c)
    case = CPOCase.CONSTRAINT_ACTIVE if nu > 0.0 else CPOCase.CONSTRAINT_INACTIVE
    return CPOStep(x, case, lam, nu, float(g @ x), c + float(b @ x))


def cpo_step(
    reward_grad: torch.Tensor,
    cost_grad: torch.Tensor,
    constraint_value: float,
    fvp: FisherVectorProduct,
    max_kl: float,
    cg_iterations: int = 10,
    cg_residual_tol: float = 1e-10,
    b_zero_tol: float = 1e-8,
    kl_tolerance: float = 1e-6,
) -> CPOStep:
    """Closed-form CPO step x for g = reward_grad, b = cost_grad, c = constraint_value (module docstring).

    Safeguard: with a few CG iterations H^-1 g and H^-1 b are inexact, so q, r, s need not satisfy
    Cauchy-Schwarz (A = q - r^2/s can come out ~0) and the closed form can leave the KL ball by
    orders of magnitude (lambda ~ 0). One more Fisher product measures 1/2 x^T H x; a step above
    delta (1 + kl_tolerance) is scaled back onto the ball. With exact solves it never triggers.
    """
    step = _closed_form_step(reward_grad, cost_grad, constraint_value, fvp, max_kl, cg_iterations,
                             cg_residual_tol, b_zero_tol)
    if step.case == CPOCase.NONFINITE or not bool(torch.any(step.direction != 0)):
        return step
    quadratic = 0.5 * float(step.direction @ fvp(step.direction))
    if math.isfinite(quadratic) and quadratic <= max_kl * (1.0 + kl_tolerance):
        return step
    if not math.isfinite(quadratic) or quadratic <= 0.0:
        return CPOStep(torch.zeros_like(step.direction), CPOCase.NONFINITE, math.nan, math.nan, 0.0,
                       float(constraint_value))
    x = step.direction * math.sqrt(max_kl / quadratic)
    return CPOStep(x, step.case, step.lagrange_lambda, step.lagrange_nu, float(reward_grad @ x),
                   float(constraint_value) + float(cost_grad @ x), rescaled=True)
