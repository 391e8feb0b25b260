"""Property-based tests (hypothesis) over random small plants.

Plants: n = 1..4 states, nu = 1..2 inputs, nr = 1..nu outputs (so every reference has a
steady state), A random with its spectral radius scaled into [0.2, 1] (stable or
marginally stable), B and C random with full rank; horizons N = 1..8; diagonal
weights; finite bounds with min < max around the steady state of the reference.

The properties:

1. the relaxed weights (eqs. 18-21) of every named reading, at outputs and inputs
   inside, near, on and outside the bounds, are never NaN, always > 0, equal to the
   equations recomputed in numpy, and finite wherever those are representable (inf
   only where a literal distance is zero, as documented, or where e^sigma overflows);
   a strict xfail records that the guarded readings' q is *not* finite everywhere;
2. the constrained (Alamir, condensed) QP answer of quadprog (and OSQP when installed)
   passes `check_solution` and meets every row and box bound within 1e-6 (1 + |b|);
3. no metric of a completed closed-loop run is NaN, except the columns documented as
   NaN ("does not apply to this law"; no step to range over), listed with the reason.

Examples are derandomized and independent of what else the process imported (the
fixture `same_examples_everywhere`), so every machine, run and worker draws the same
examples, and a failure in CI reproduces locally. CasADi builds dominate the time:
horizons and example counts are small, and builds are cached per (plant, N, ...) across
examples.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, example, given, settings
from hypothesis import strategies as st
from test_formulation import make_plant

from mpcbench import tolerance
from mpcbench.controllers.constrained import ConstrainedMPC
from mpcbench.controllers.relaxed import ConstantWeightMPC, RelaxedMPC
from mpcbench.formulations.alamir import AlamirSettings, alamir_condensed
from mpcbench.formulations.relaxed import READINGS, reading_from_spec, weights_function
from mpcbench.metrics import run_metrics
from mpcbench.model import Plant
from mpcbench.qp import check_solution
from mpcbench.scenario import Scenario
from mpcbench.simulate import simulate
from mpcbench.solvers import is_installed, make_backend

pytestmark = pytest.mark.slow  # whole closed loops or studies: `-m "not slow"` skips them

PROPERTY_SETTINGS = {
    "deadline": None,
    "derandomize": True,
    "database": None,
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.filter_too_much],
}
DBL_MAX = float(np.finfo(float).max)


@pytest.fixture(autouse=True, scope="module")
def same_examples_everywhere():
    """Hypothesis draws about 5 % of its numbers from the constants written in every
    local module in sys.modules (mpcbench's, a user plant file's, a generated solver's).
    Which of those a pytest-xdist worker has imported depends on the tests it ran before,
    so with `derandomize` alone the examples still changed from run to run: one run drew
    u(k-2) = -5e-324 and failed, the next did not. Here that pool is empty, so the
    examples depend on the strategies alone. The hook is internal to Hypothesis: where a
    version has no such pool, there is nothing to pin."""
    from hypothesis.internal.conjecture import providers

    if not hasattr(providers, "_get_local_constants"):
        yield
        return
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(providers, "_get_local_constants", providers.Constants)
        providers.CONSTANTS_CACHE.cache.clear()
        yield
    providers.CONSTANTS_CACHE.cache.clear()


QP_BACKENDS = ["quadprog"] + (["osqp"] if is_installed("osqp") else [])
LOG_MAX = math.log(np.finfo(float).max)
"""ln of the largest double (~709.78): exp overflows to inf above it."""
ROW_RTOL = tolerance.VIOLATION_RTOL


# --------------------------------------------------------------------------- plants


@st.composite
def plants(draw: st.DrawFn, max_n: int = 4) -> Plant:
    """A random plant as described in the module docstring. The matrices come from a
    drawn numpy seed (they shrink poorly, but a failure prints them in the Plant)."""
    n = draw(st.integers(1, max_n))
    nu = draw(st.integers(1, 2))
    nr = draw(st.integers(1, nu))
    seed = draw(st.integers(0, 2**32 - 1))
    rho = draw(st.sampled_from([0.2, 0.5, 0.8, 0.95, 1.0]))
    rng = np.random.default_rng(seed)
    A = rng.uniform(-1.0, 1.0, (n, n))
    radius = float(np.max(np.abs(np.linalg.eigvals(A))))
    A = A * (rho / radius) if radius > 1e-9 else np.diag(np.full(n, rho))
    B = rng.uniform(-1.0, 1.0, (n, nu))
    C = rng.uniform(-1.0, 1.0, (nr, n))
    assume(np.linalg.svd(B, compute_uv=False).min() > 0.1)
    assume(np.linalg.svd(C, compute_uv=False).min() > 0.1)
    return _plant(A, B, C)


def _plant(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> Plant:
    """test_formulation's random plant, sampled at 0.1 s."""
    return replace(make_plant(A, B, C), Ts=0.1)


def _steady_state(plant: Plant, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x_ss, u_ss) holding y = w, filtered to well-posed ones (exact, moderate input)."""
    x_ss, u_ss = plant.steady_state(w)
    assume(np.allclose(plant.A @ x_ss + plant.B @ u_ss, x_ss, atol=1e-9))
    assume(np.allclose(plant.C @ x_ss, w, atol=1e-9))
    assume(np.max(np.abs(u_ss)) <= 20.0)
    return x_ss, u_ss


margins = st.floats(0.05, 3.0)


def _around(draw: st.DrawFn, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Finite bounds lo < centre < hi with random margins on each side."""
    lo = np.array([c - draw(margins) for c in centre])
    hi = np.array([c + draw(margins) for c in centre])
    return lo, hi


# ------------------------------------------------------------- 1. relaxed weights

GUARDED = {name for name, (reading, _) in READINGS.items() if reading.distance == "guarded"}
LITERAL = set(READINGS) - GUARDED


@cache
def _weights(name: str, nr: int, nu: int):
    return weights_function(nr, nu, reading_from_spec(name))


def _distance(v: np.ndarray, lo: np.ndarray, hi: np.ndarray, guarded: bool, eps: float):
    if not guarded:
        return np.minimum(np.abs(v - hi), np.abs(v - lo))
    return np.maximum(np.minimum(v - lo, hi - v), eps)


def _reference(name: str, data: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Eqs. 18-21 written again in numpy, in double: c = 1/d is +inf where a literal
    distance d is zero or below 1/DBL_MAX ~ 5.6e-309 (a subnormal), and sigma where
    |y^ - w| / d passes DBL_MAX. `log_q` = ln q per output (sigma c for 'exp-product',
    sigma + ln c for 'exp-times-c'), `overflow` the largest exponent the code's exp or
    product meets (q is +inf in floating point once it passes ln DBL_MAX), and r."""
    reading = READINGS[name][0]
    guarded = reading.distance == "guarded"
    y_hat = 2 * data["y"] - data["y_prev"]
    u_hat = 2 * data["u1"] - data["u2"]
    du_hat, du_prev = data["u1"] - data["u2"], data["u2"] - data["u3"]
    if reading.previous_increment == "same-increment":
        du_prev = du_hat
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        c = 1 / _distance(u_hat, data["umin"], data["umax"], guarded, reading.guard_eps)
        d_y = _distance(y_hat, data["ymin"], data["ymax"], guarded, reading.guard_eps)
        sigma = data["alpha"] + np.abs(y_hat - data["w"]) / d_y
        c_out = c if reading.c_rule == "paired" else np.full(len(y_hat), np.max(c))
        if reading.q_form == "exp-product":
            log_q = overflow = sigma * c_out
        else:
            log_q = sigma + np.log(c_out)
            overflow = np.maximum(sigma, log_q)
    return {"log_q": log_q, "overflow": overflow, "c": c, "r": c + np.abs(du_hat - du_prev)}


REGIONS = ("inside", "near-lower", "near-upper", "lower", "upper", "below", "above")


@st.composite
def signal(draw: st.DrawFn, lo: float, hi: float) -> tuple[float, float]:
    """(v, v_prev) whose prediction 2 v - v_prev lies in a random region of [lo, hi]:
    strictly inside, inside within 2e-3 of a bound (under the guard's floor), exactly on
    a bound (v = v_prev = bound, so 2 v - v_prev is the bound in floating point), or
    outside by up to 2 units."""
    region = draw(st.sampled_from(REGIONS))
    if region in ("lower", "upper"):
        b = lo if region == "lower" else hi
        return b, b
    gap = draw(st.floats(1e-6, 2e-3))
    if region == "inside":
        target = draw(st.floats(lo, hi, exclude_min=True, exclude_max=True))
    elif region.startswith("near"):
        target = lo + gap if region == "near-lower" else hi - gap
    elif region == "below":
        target = lo - draw(st.floats(1e-3, 2.0))
    else:
        target = hi + draw(st.floats(1e-3, 2.0))
    v = draw(st.floats(-5.0, 5.0))
    return v, 2 * v - target


@st.composite
def weight_data(draw: st.DrawFn) -> tuple[str, int, int, dict[str, np.ndarray]]:
    """A named reading, sizes nr <= nu, and the weights' inputs (history, bounds, w)."""
    nu = draw(st.integers(1, 2))
    nr = draw(st.integers(1, nu))
    name = draw(st.sampled_from(sorted(READINGS)))
    data: dict[str, np.ndarray] = {}
    for prefix, size in (("y", nr), ("u", nu)):
        lo, hi = _around(draw, np.array([draw(st.floats(-2.0, 2.0)) for _ in range(size)]))
        data[f"{prefix}min"], data[f"{prefix}max"] = lo, hi
    ys = [draw(signal(lo, hi)) for lo, hi in zip(data["ymin"], data["ymax"], strict=True)]
    us = [draw(signal(lo, hi)) for lo, hi in zip(data["umin"], data["umax"], strict=True)]
    data["y"], data["y_prev"] = (np.array(v) for v in zip(*ys, strict=True))
    data["u1"], data["u2"] = (np.array(v) for v in zip(*us, strict=True))
    data["u3"] = np.array([draw(st.floats(-5.0, 5.0)) for _ in range(nu)])
    # The reference lies in the output bounds (where its steady state is feasible). For
    # the literal readings strictly inside: with w on a bound and y^ = w there, the
    # literal sigma is |y^ - w| / 0 = 0 / 0 = NaN (the finite-weight check turns that
    # into a law-failed step too); the guarded readings may have w on a bound.
    strict = name in LITERAL
    data["w"] = np.array(
        [
            draw(st.floats(lo, hi, exclude_min=strict, exclude_max=strict))
            for lo, hi in zip(data["ymin"], data["ymax"], strict=True)
        ]
    )
    data["alpha"] = np.array(draw(st.floats(0.01, 5.0)))
    return name, nr, nu, data


def _evaluate(name: str, nr: int, nu: int, data: dict[str, np.ndarray]):
    function = _weights(name, nr, nu)
    keys = ("y", "y_prev", "u1", "u2", "u3", "w", "ymin", "ymax", "umin", "umax", "alpha")
    q, r = function(*(data[k] for k in keys))
    return np.array(q, dtype=float).reshape(-1), np.array(r, dtype=float).reshape(-1)


SUBNORMAL_DISTANCE = (
    "exp-times-c",
    1,
    1,
    {
        **{k: np.array([v]) for k, v in (("y", 0.5), ("y_prev", 0.5), ("w", 0.2))},
        **{k: np.array([v]) for k, v in (("ymin", -1.0), ("ymax", 1.0), ("umin", 0.0))},
        **{k: np.array([v]) for k, v in (("umax", 1.0), ("u1", 0.0), ("u2", -5e-324))},
        "u3": np.array([0.0]),
        "alpha": np.array(1.0),
    },
)
"""u^ = 2 * 0 - (-5e-324) = 5e-324 above umin = 0: a nonzero distance whose 1/d overflows
(the example a worker once drew from Hypothesis' pool of constants)."""


@settings(max_examples=1000, **PROPERTY_SETTINGS)
@given(weight_data())
@example(SUBNORMAL_DISTANCE)
def test_relaxed_weights_are_what_the_reading_guarantees(case) -> None:
    """For every named reading, at outputs and inputs inside, near (under guard_eps), on
    and outside the bounds, q and r are never NaN and always > 0, and:

    - guarded readings (distance floored at guard_eps): r is finite, at most
      c + |du^ - du^p| with c <= 1/guard_eps, and sigma, c are finite everywhere; q is finite
      exactly where eq. 20's exponent is representable. The guard bounds the
      *distances*, not the exponential: q = e^sigma c (or e^(sigma c)) overflows to
      +inf once sigma ~ |y^ - w| / guard_eps passes ln DBL_MAX ~ 709.8, i.e. with y^
      within guard_eps of a bound or outside, and |y^ - w| > ~0.71 guard_eps / 1e-3.
      Nothing documents that region; the law's finite-weight check makes such a step
      'law-failed' (docs/statuses.md); test_guarded_weights_are_finite_everywhere
      (strict xfail) pins down the minimal counterexample.
    - literal readings: the same off the bounds. On a bound the literal distance is
      zero, as documented (README "zero on a bound", tests/test_readings.py): c = 1/0
      = inf on an input bound gives r = inf and q = inf on the outputs paired with it
      (all outputs under c_rule 'max'), and sigma = |y^ - w| / 0 = inf on an output
      bound gives that output's q = inf.

    Either way q and r equal eqs. 18-21 recomputed independently in numpy.

    Why: the law's finite-weight check is the only thing between these values and the
    Hessian; a NaN weight, or an infinity where the formula has a finite value, would be
    a numerical failure of the reading that no documented rule accounts for.
    """
    name, nr, nu, data = case
    reading = READINGS[name][0]
    if reading.c_rule == "paired" and nr != nu:
        with pytest.raises(ValueError, match="c_rule"):
            _weights(name, nr, nu)
        return
    q, r = _evaluate(name, nr, nu, data)
    family = "guarded" if name in GUARDED else "literal"
    event(f"{family}: q finite {bool(np.all(np.isfinite(q)))}")
    assert q.shape == (nr,) and r.shape == (nu,)
    assert not np.any(np.isnan(q)) and not np.any(np.isnan(r)), (q, r)
    assert np.all(q > 0) and np.all(r > 0), (q, r)
    expected = _reference(name, data)
    np.testing.assert_allclose(r, expected["r"], rtol=1e-12, atol=1e-12)
    if name in GUARDED:
        assert np.all(np.isfinite(r)) and np.all(expected["c"] <= 1 / reading.guard_eps)
        assert np.all(np.isfinite(expected["overflow"])), expected
    else:
        # Infinite where 1/d overflows: d = 0 on a bound, or 0 < d < 1/DBL_MAX (a
        # subnormal distance: u(k-1) = 0, u(k-2) = -5e-324 against a bound at 0).
        y_hat = 2 * data["y"] - data["y_prev"]
        u_hat = 2 * data["u1"] - data["u2"]
        d_y = np.minimum(np.abs(y_hat - data["ymin"]), np.abs(y_hat - data["ymax"]))
        d_u = np.minimum(np.abs(u_hat - data["umin"]), np.abs(u_hat - data["umax"]))
        with np.errstate(over="ignore"):  # d_y * DBL_MAX overflows for d_y > 1: no inf there
            on_y = (d_y == 0) | (np.abs(y_hat - data["w"]) > d_y * DBL_MAX)
        on_u = d_u < 1 / DBL_MAX
        assert np.all(np.isinf(r) == on_u), (r, on_u)
        on_u_out = on_u if reading.c_rule == "paired" else np.full(nr, on_u.any())
        assert np.all(np.isinf(expected["overflow"]) == (on_y | on_u_out)), expected
    representable = expected["overflow"] < LOG_MAX - 1.0
    overflows = expected["overflow"] > LOG_MAX + 1.0
    assert np.all(np.isfinite(q[representable])), (q, expected)
    assert np.all(q[overflows] == np.inf), (q, expected)
    np.testing.assert_allclose(
        np.log(q[representable]), expected["log_q"][representable], rtol=1e-9, atol=1e-9
    )


def test_guarded_weights_overflow_only_through_the_exponent() -> None:
    """The guard floors the distances at guard_eps, not the exponent of eq. 20: a guarded
    q is +inf exactly when sigma = alpha + |y^ - w| / guard_eps passes ln(DBL_MAX) ~ 709.8
    (docs/readings.md), and the law-failed fallback then holds the input. Hypothesis'
    minimal case: nr = nu = 1, bounds [-1, 1], y = y_prev = -1 (on ymin), inputs at rest
    at 0, alpha = 1. With w = 0, sigma = 1 + 1 / 1e-3 = 1001: q = inf. With w = -0.3,
    sigma = 1 + 0.7 / 1e-3 = 701: q = e^701 c, finite."""
    data = {
        "y": np.array([-1.0]),
        "y_prev": np.array([-1.0]),
        "u1": np.array([0.0]),
        "u2": np.array([0.0]),
        "u3": np.array([0.0]),
        "w": np.array([0.0]),
        "ymin": np.array([-1.0]),
        "ymax": np.array([1.0]),
        "umin": np.array([-1.0]),
        "umax": np.array([1.0]),
        "alpha": np.array(1.0),
    }
    for name in sorted(GUARDED):
        q, r = _evaluate(name, 1, 1, data)
        assert np.all(np.isposinf(q)) and np.all(np.isfinite(r)), (name, q, r)
        q, r = _evaluate(name, 1, 1, {**data, "w": np.array([-0.3])})
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(r)), (name, q, r)


# ------------------------------------------------------- 2. constrained QP answer


_FORMULATIONS: dict[tuple, object] = {}


def _alamir(plant: Plant, N: int, q: tuple[float, ...], r: tuple[float, ...]):
    """The condensed Alamir formulation and its lean step data, built once per
    (plant, N, q, r): hypothesis revisits examples while it explores and shrinks."""
    key = (plant.A.tobytes(), plant.B.tobytes(), plant.C.tobytes(), plant.B.shape, N, q, r)
    if key not in _FORMULATIONS:
        formulation = alamir_condensed(plant, AlamirSettings.checked(plant, N, q, r))
        _FORMULATIONS[key] = (formulation, formulation.step_data(lean=True))
    return _FORMULATIONS[key]


@st.composite
def diagonal_weights(draw: st.DrawFn, size: int, low: float) -> tuple[float, ...]:
    return tuple(draw(st.sampled_from([low, 0.1, 1.0, 10.0])) for _ in range(size))


@st.composite
def qp_cases(draw: st.DrawFn):
    plant = draw(plants())
    N = draw(st.integers(1, 8))
    q = draw(diagonal_weights(plant.nr, 0.0))
    r = draw(diagonal_weights(plant.nu, 0.01))
    w = np.array([draw(st.floats(-2.0, 2.0)) for _ in range(plant.nr)])
    x_ss, u_ss = _steady_state(plant, w)
    ymin, ymax = _around(draw, w)
    umin, umax = _around(draw, u_ss)
    # A state near the steady state, close enough that holding u_ss keeps the outputs
    # inside their bounds over the horizon: the hard-constrained QP is feasible.
    direction = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(plant.n)])
    free, power = [], np.eye(plant.n)
    for _ in range(N):
        power = plant.A @ power
        free.append(plant.C @ power @ direction)
    spread = max(float(np.max(np.abs(free))), 1e-12)
    room = 0.5 * min(np.min(w - ymin), np.min(ymax - w))
    scale = draw(st.floats(0.0, 1.0)) * min(1.0, room / spread)
    x = x_ss + scale * direction
    u_prev = np.clip(u_ss + np.array([draw(st.floats(-1, 1)) for _ in range(plant.nu)]), umin, umax)
    # Reference over the horizon: the steady-state one, or a random one (still feasible:
    # the reference only enters the cost).
    if draw(st.booleans()):
        w_tilde = np.tile(w, N)
    else:
        w_tilde = np.array([draw(st.floats(-4.0, 4.0)) for _ in range(N * plant.nr)])
    return plant, N, q, r, (x, x, u_prev, w_tilde, ymin, ymax, umin, umax)


@settings(max_examples=100, **PROPERTY_SETTINGS)
@given(qp_cases())
def test_constrained_qp_answer_meets_its_constraints(case) -> None:
    """The condensed Alamir QP of a random plant, from a random feasible state, reference
    and bounds: each backend's answer passes check_solution (primal, stationarity,
    complementarity recomputed from the data) and every row and box bound of the QP
    holds within 1e-6 (1 + |b|).

    Why: constrained MPC is the benchmark's reference; a backend whose accepted answer
    breaks the very constraints the comparison is about would make every violation
    count and verdict against it meaningless.
    """
    plant, N, q, r, params = case
    formulation, step_data = _alamir(plant, N, q, r)
    step = step_data(*params)
    A = formulation.shape.A
    for name in QP_BACKENDS:
        backend = make_backend(name, warm_start=False)
        backend.setup(formulation.shape, step)
        solution = backend.solve(step)
        check = check_solution(formulation.shape, step, solution)
        assert solution.found, (name, solution.status)
        assert check.ok, (name, check)
        z = solution.x
        rows = A @ z
        for value, lo, hi in ((rows, step.lower, step.upper), (z, step.lb, step.ub)):
            assert np.all(value >= lo - ROW_RTOL * (1 + np.abs(lo))), (name, value - lo)
            assert np.all(value <= hi + ROW_RTOL * (1 + np.abs(hi))), (name, hi - value)
        if name == "quadprog":
            active = int(np.count_nonzero(np.concatenate([solution.y, solution.z])))
            event(f"quadprog: {min(active, 3)}{'+' if active >= 3 else ''} active constraints")


# ---------------------------------------------------------- 3. metrics of a run

NOT_CONSTRAINED = {
    # docs/metrics.md: "NaN (empty) means 'does not apply to this law'".
    "update_us_median": "a QP backend's data update: no backend here",
    "iterations_max": "constrained MPC only: no iterative solver",
    "primal_residual_max": "constrained MPC only: no QP answer to check",
    "active_y_steps": "constrained MPC only: no constraint to be active",
    "active_u_steps": "constrained MPC only: no constraint to be active",
}


NO_GAIN_EVER = {
    # metrics.py: S_N's range is over "steps where the law had a gain" and activity flags
    # are NaN "when the controller does not report the flag". A law-failed step applies
    # the fallback input without a gain or a plan, so when *every* step law-failed
    # (complete under the default 'fallback' policy) these have no step to range over.
    # docs/metrics.md says only "NaN (empty) means ... 'no rows'" -- a documentation gap.
    "sn_min": "no step had a gain (every step law-failed)",
    "sn_max": "no step had a gain (every step law-failed)",
    "plan_breaks_y_steps": "no step had a plan to check (every step law-failed)",
    "plan_breaks_u_steps": "no step had a plan to check (every step law-failed)",
}


def nan_by_design(kind: str, plant: Plant, row: dict[str, object]) -> dict[str, str]:
    """Columns documented as NaN for this law and run, with the reason."""
    if kind == "unconstrained":
        return NOT_CONSTRAINED
    if kind == "relaxed":
        every_step_failed = row["law_failed_steps"] == row["steps"]
        return NOT_CONSTRAINED | (NO_GAIN_EVER if every_step_failed else {})
    no_weights = "weight ranges: NaN for laws without per-step diagonal weights (metrics.py)"
    columns = [f"q{i}_{end}" for i in range(1, plant.nr + 1) for end in ("min", "max")]
    columns += [f"r{j}_{end}" for j in range(1, plant.nu + 1) for end in ("min", "max")]
    return dict.fromkeys(columns, no_weights)


STEPS = 15


@st.composite
def scenarios(draw: st.DrawFn):
    plant = draw(plants(max_n=3))
    N = draw(st.integers(1, 5))
    w1 = np.array([draw(st.floats(-2.0, 2.0)) for _ in range(plant.nr)])
    w2 = np.array([draw(st.floats(-2.0, 2.0)) for _ in range(plant.nr)])
    _, u1 = _steady_state(plant, w1)
    _, u2 = _steady_state(plant, w2)
    ymin, ymax = _around(draw, np.minimum(w1, w2))
    ymax = np.maximum(ymax, np.maximum(w1, w2) + draw(margins))
    umin, umax = _around(draw, np.minimum(u1, u2))
    umax = np.maximum(umax, np.maximum(u1, u2) + draw(margins))
    change = draw(st.integers(1, STEPS - 1))
    scenario = Scenario.from_changes(
        "random",
        plant,
        STEPS * plant.Ts,
        reference=[(0.0, w1.tolist()), (round(change * plant.Ts, 10), w2.tolist())],
        bounds=[(0.0, {"ymin": ymin, "ymax": ymax, "umin": umin, "umax": umax})],
    )
    return plant, N, scenario


def _law(kind: str, plant: Plant, N: int, data: st.DataObject):
    if kind == "relaxed":
        names = [n for n, (rd, _) in READINGS.items() if rd.c_rule == "max" or plant.nr == plant.nu]
        name = data.draw(st.sampled_from(sorted(names)), label="reading")
        alpha = data.draw(st.sampled_from([0.1, 1.0]), label="alpha")
        return RelaxedMPC(plant, N, alpha, reading_from_spec(name), path="dense")
    q = data.draw(diagonal_weights(plant.nr, 0.0), label="q")
    r = data.draw(diagonal_weights(plant.nu, 0.01), label="r")
    if kind == "unconstrained":
        return ConstantWeightMPC(plant, N, list(q), list(r))
    formulation, _ = _alamir(plant, N, q, r)
    return ConstrainedMPC(plant, formulation, make_backend("quadprog"))


@settings(max_examples=100, **PROPERTY_SETTINGS)
@given(scenarios(), st.sampled_from(["relaxed", "unconstrained", "alamir"]), st.data())
def test_no_metric_of_a_complete_run_is_nan(case, kind: str, data: st.DataObject) -> None:
    """A 15-step scenario with one reference step, run by the relaxed law (dense path,
    a random named reading), the constant-weight law, or constrained MPC on quadprog:
    when the run is complete, no float metric is NaN except the columns listed in
    `nan_by_design` (docs/metrics.md: NaN where a column does not apply to the law;
    metrics.py: no step to range over when every step of the relaxed law law-failed).
    inf is allowed: settling time is inf when never settled (docs/metrics.md), and a
    weight range is inf after a law-failed step of a reading whose q overflowed.

    Why: metrics.csv feeds ratios and verdicts; a NaN in a complete run's row would drop
    it silently from a comparison (NaN compares false) instead of reporting a number.
    """
    plant, N, scenario = case
    controller = _law(kind, plant, N, data)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        traj = simulate(plant, scenario, controller)
        row = run_metrics(traj)
    event(f"{kind}: status {row['status']}, complete {row['complete']}")
    assume(row["complete"])
    allowed = nan_by_design(kind, plant, row)
    nan = sorted(
        key
        for key, value in row.items()
        if isinstance(value, float) and math.isnan(value) and key not in allowed
    )
    assert not nan, (nan, row["status"], traj.message)
