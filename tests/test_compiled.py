"""The compiled relaxed step against the weights Function and an independent dense eq. 14.

The dense reference is built here from prediction_matrices (H, F1 and f of eq. 13 for
diagonal weights), sharing no code with the Riccati recursion it checks. The lean
per-step API (reset / compute / set_last_input, history kept in the C input vector) is
checked against the per-argument SX Function evaluated directly, with the history kept
here by hand, and against the slow reference `step`.
"""

from __future__ import annotations

import zlib
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from reference import random_plant
from test_formulation import make_plant

from mpcbench.controllers.relaxed import RelaxedMPC
from mpcbench.errors import CompilerUnavailable
from mpcbench.fastpaths.compiled import (
    INPUT_LAYOUT,
    OUTPUT_LAYOUT,
    STAGE_BLOCK,
    CompiledPath,
    generate_source,
    relaxed_step_function,
)
from mpcbench.formulations.relaxed import (
    READINGS,
    log_weights_function,
    reading_from_spec,
    weights_function,
)
from mpcbench.judge import Judged
from mpcbench.model import Plant, prediction_matrices
from mpcbench.plants import get_plant
from mpcbench.simulate import simulate
from mpcbench.studyfile import load_study
from mpcbench.toolchain import find_compiler

pytestmark = pytest.mark.slow  # whole closed loops or studies: `-m "not slow"` skips them

try:
    find_compiler()
except CompilerUnavailable as exc:
    pytest.skip(f"no C compiler for the compiled fast path ({exc})", allow_module_level=True)

READING_NAMES = ["bounded", "exp-times-c"]
RANDOM_CASES = [(3, 1, 1, 5), (3, 2, 2, 8), (5, 3, 3, 12)]  # n, nu, nr, N (paired: nr == nu)


def bundled(name: str, N: int, alpha: float) -> tuple[Plant, int, float]:
    return get_plant(name), N, alpha


def random_case(n: int, nu: int, nr: int, N: int) -> tuple[Plant, int, float]:
    rng = np.random.default_rng(1000 * n + 100 * nu + 10 * nr + N)
    return make_plant(*random_plant(rng, n, nu, nr)), N, float(rng.uniform(1.0, 5.0))


CASES = {
    "tape_transport-N10": lambda: bundled("tape_transport", 10, 3.7),
    "boeing747_lateral-N20": lambda: bundled("boeing747_lateral", 20, 4.5),
    **{f"random-{'-'.join(map(str, c))}": (lambda c=c: random_case(*c)) for c in RANDOM_CASES},
}


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory):
    return tmp_path_factory.mktemp("compiled-cache")


def random_point(rng: np.random.Generator, plant: Plant, N: int) -> dict[str, np.ndarray]:
    """Bounds, and a state, history and reference with y(k), y^, u^ and w~ in the middle of
    the bounds (the weights stay moderate: H's condition number is below ~1e6)."""
    nr, nu = plant.nr, plant.nu
    ymin = -rng.uniform(0.5, 3.0, nr)
    ymax = rng.uniform(0.5, 3.0, nr)
    umin = -rng.uniform(0.5, 3.0, nu)
    umax = rng.uniform(0.5, 3.0, nu)

    def inside(lo: np.ndarray, hi: np.ndarray, size: tuple[int, ...] = ()) -> np.ndarray:
        return lo + (hi - lo) * rng.uniform(0.3, 0.7, size + lo.shape)

    y, y_hat = inside(ymin, ymax), inside(ymin, ymax)
    y_prev = 2 * y - y_hat  # y^ = 2 y(k) - y(k-1)
    # y = C x exactly (C has full row rank), plus a null-space component
    C = plant.C
    x = np.linalg.lstsq(C, y, rcond=None)[0]
    null = np.eye(plant.n) - np.linalg.pinv(C) @ C
    x = x + null @ rng.standard_normal(plant.n)
    u_hat, u2, u3 = inside(umin, umax), inside(umin, umax), inside(umin, umax)
    u1 = (u_hat + u2) / 2  # u^ = 2 u(k-1) - u(k-2)
    return {
        "x": x,
        "y_prev": y_prev,
        "u_km1": u1,
        "u_km2": u2,
        "u_km3": u3,
        "w_tilde": inside(ymin, ymax, (N,)),
        "ymin": ymin,
        "ymax": ymax,
        "umin": umin,
        "umax": umax,
    }


def dense_first_move(
    plant: Plant, N: int, q: np.ndarray, r: np.ndarray, x: np.ndarray, w_tilde: np.ndarray, u_p
) -> tuple[np.ndarray, np.ndarray]:
    """u(k) and K_N = Pi_1 H^-1 F1 of the dense closed form (eqs. 13-14, no 1/2 in J)."""
    pr = prediction_matrices(plant, N)
    Qt, Rt = np.diag(np.tile(q, N)), np.diag(np.tile(r, N))
    H = 2.0 * (pr.CPsi.T @ Qt @ pr.CPsi + pr.D.T @ Rt @ pr.D)
    F1 = 2.0 * pr.CPsi.T @ Qt @ pr.CPhi
    f = F1 @ x - 2.0 * pr.CPsi.T @ Qt @ w_tilde.reshape(-1)
    f[: plant.nu] -= 2.0 * r * u_p
    u_tilde = -np.linalg.solve(H, f)
    K = np.linalg.solve(H, F1)
    return u_tilde[: plant.nu], K[: plant.nu]


@pytest.mark.parametrize("arithmetic", ["double", "exact"])
@pytest.mark.parametrize("reading_name", READING_NAMES)
@pytest.mark.parametrize("case", list(CASES))
def test_compiled_step_equals_weights_and_dense_closed_form(
    case: str, reading_name: str, arithmetic: str, cache_dir
) -> None:
    # Exact arithmetic: the q and r blocks hold log q and log r, the recursion runs on the
    # weights over the largest (the same minimiser as the weights themselves).
    plant, N, alpha = CASES[case]()
    reading = replace(reading_from_spec(reading_name), arithmetic=arithmetic)
    path = CompiledPath(plant, N, reading, cache_dir)
    exact = arithmetic == "exact"
    weights = (log_weights_function if exact else weights_function)(plant.nr, plant.nu, reading)
    rng = np.random.default_rng(zlib.crc32(f"{case}/{reading_name}".encode()))
    for _ in range(5):
        p = random_point(rng, plant, N)
        u, K_N, q, r = path.step(**p, alpha=alpha)
        assert u.shape == (plant.nu,) and K_N.shape == (plant.nu, plant.n)
        assert q.shape == (plant.nr,) and r.shape == (plant.nu,)
        args = [plant.C @ p["x"], p["y_prev"], p["u_km1"], p["u_km2"], p["u_km3"]]
        args += [p["w_tilde"][0], p["ymin"], p["ymax"], p["umin"], p["umax"], alpha]
        q_ref, r_ref = (np.asarray(v).reshape(-1) for v in weights(*args))
        np.testing.assert_allclose(q, q_ref, rtol=1e-12)
        np.testing.assert_allclose(r, r_ref, rtol=1e-12)
        if exact:
            q_ref, r_ref = np.exp(q_ref), np.exp(r_ref)
        u_ref, K_ref = dense_first_move(plant, N, q_ref, r_ref, p["x"], p["w_tilde"], p["u_km1"])
        np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(u_ref)))
        np.testing.assert_allclose(K_N, K_ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(K_ref)))


def test_stacked_reference_views_and_copies(cache_dir) -> None:
    plant, N, alpha = CASES["boeing747_lateral-N20"]()
    path = CompiledPath(plant, N, READINGS["bounded"][0], cache_dir)
    p = random_point(np.random.default_rng(3), plant, N)
    copies = path.step(**p, alpha=alpha)
    stacked = {**p, "w_tilde": p["w_tilde"].reshape(-1)}
    views = path.step(**stacked, alpha=alpha, copy=False)
    for a, b in zip(copies, views, strict=True):
        np.testing.assert_array_equal(a, b)
        assert not b.flags.writeable
    path.step(**random_point(np.random.default_rng(4), plant, N), alpha=alpha)
    assert not np.array_equal(views[0], copies[0])  # views follow the buffer, copies do not


def test_second_construction_reuses_the_cached_library(tmp_path) -> None:
    plant, N, alpha = CASES["tape_transport-N10"]()
    reading = READINGS["bounded"][0]
    first = CompiledPath(plant, N, reading, tmp_path)
    assert first.compiled and first.compile_seconds is not None and first.so_path.is_file()
    mtime = first.so_path.stat().st_mtime_ns
    second = CompiledPath(plant, N, reading, tmp_path)
    assert not second.compiled and second.compile_seconds is None
    assert second.so_path == first.so_path and second.so_path.stat().st_mtime_ns == mtime
    assert [f.name for f in tmp_path.iterdir()] == [first.so_path.name]  # no build leftovers
    p = random_point(np.random.default_rng(5), plant, N)
    for a, b in zip(first.step(**p, alpha=alpha), second.step(**p, alpha=alpha), strict=True):
        np.testing.assert_array_equal(a, b)
    other = CompiledPath(plant, N, READINGS["exp-times-c"][0], tmp_path)
    assert other.compiled and other.so_path != first.so_path  # the reading is in the key


def test_missing_compiler_raises_compiler_unavailable(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    plant, N, _ = CASES["tape_transport-N10"]()
    with pytest.raises(CompilerUnavailable, match="not an executable") as info:
        CompiledPath(plant, N, READINGS["bounded"][0], tmp_path / "cache")
    assert "\n" not in str(info.value)
    assert not any((tmp_path / "cache").glob("*.so"))


def test_failing_compiler_raises_compiler_unavailable(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("CC", "false")  # found on PATH, exits 1
    plant, N, _ = CASES["tape_transport-N10"]()
    with pytest.raises(CompilerUnavailable, match="failed") as info:
        CompiledPath(plant, N, READINGS["bounded"][0], tmp_path)
    assert "\n" not in str(info.value)
    assert not any(tmp_path.iterdir())  # the build directory is cleaned up


def test_cached_library_needs_no_compiler(cache_dir, monkeypatch) -> None:
    plant, N, _ = CASES["tape_transport-N10"]()
    CompiledPath(plant, N, READINGS["bounded"][0], cache_dir)
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert not CompiledPath(plant, N, READINGS["bounded"][0], cache_dir).compiled


def test_non_finite_weights_are_returned(cache_dir) -> None:
    # Literal distance (exp-times-c): u^ exactly on a bound gives c = 1/0 = inf.
    plant, N, alpha = CASES["tape_transport-N10"]()
    path = CompiledPath(plant, N, READINGS["exp-times-c"][0], cache_dir)
    p = random_point(np.random.default_rng(6), plant, N)
    p["u_km1"], p["u_km2"] = p["umax"].copy(), p["umax"].copy()
    u, K_N, q, r = path.step(**p, alpha=alpha)
    assert not (np.all(np.isfinite(q)) and np.all(np.isfinite(r)))
    path.reset(p["x"], p["umax"], alpha)  # u_km1 = u_km2 = umax: the same u^ on the bound
    path.compute(*step_data(p))
    assert not (np.all(np.isfinite(path.q)) and np.all(np.isfinite(path.r)))


def test_unwritable_cache_raises_compiler_unavailable(tmp_path) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    plant, N, _ = CASES["tape_transport-N10"]()
    with pytest.raises(CompilerUnavailable, match="cannot build"):
        CompiledPath(plant, N, READINGS["bounded"][0], blocker / "cache")


# --- the lean per-step API ---------------------------------------------------------------

LOOP_CASES = [
    (case, reading)
    for case in ("tape_transport-N10", "boeing747_lateral-N20", "random-3-2-2-8")
    for reading in ("bounded", "guarded")
    if (case, reading) != ("boeing747_lateral-N20", "guarded")  # unclipped: exp overflows
] + [("boeing747_lateral-N20", "bounded-max-c")]


def step_data(p: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """compute()'s arguments from a random_point."""
    return p["x"], p["w_tilde"], p["ymin"], p["ymax"], p["umin"], p["umax"]


class HandLaw:
    """The law's history kept by hand around the per-argument SX Function (the reference):
    at rest after reset, then y_prev = C x, u_km1 = u applied, u_km2, u_km3 shifted."""

    def __init__(self, plant: Plant, N: int, reading, x0, u0, alpha: float) -> None:
        self.plant, self.reading, self.alpha = plant, reading, alpha
        self.function = relaxed_step_function(plant, N, reading, packed=False)
        self.y_prev = plant.C @ x0
        self.u = [np.array(u0, dtype=float)] * 3  # u_km1, u_km2, u_km3

    def step(self, x, w_tilde, ymin, ymax, umin, umax) -> dict[str, np.ndarray]:
        args = [x, self.y_prev, *self.u, w_tilde.reshape(-1), ymin, ymax, umin, umax]
        u, K_N, q, r = (np.asarray(v) for v in self.function(*args, self.alpha))
        u = u.reshape(-1)
        applied = np.clip(u, umin, umax) if self.reading.saturate_input else u
        self.y_prev, self.u = self.plant.C @ x, [applied, self.u[0], self.u[1]]
        return {"u": applied, "u_unsaturated": u, "K_N": K_N, "q": q.reshape(-1), "r": r}


def assert_close(actual: np.ndarray, desired: np.ndarray) -> None:
    desired = np.asarray(desired).reshape(np.shape(actual))
    scale = max(1.0, float(np.max(np.abs(desired))))
    np.testing.assert_allclose(actual, desired, rtol=1e-12, atol=1e-12 * scale)


@pytest.mark.parametrize(("case", "reading_name"), LOOP_CASES)
def test_compute_closed_loop_equals_reference(case: str, reading_name: str, cache_dir) -> None:
    # Tight input bounds so that the saturating readings clip on some steps.
    plant, N, alpha = CASES[case]()
    reading = reading_from_spec(reading_name)
    path = CompiledPath(plant, N, reading, cache_dir)
    slow = CompiledPath(plant, N, reading, cache_dir)  # the old per-argument step()
    rng = np.random.default_rng(zlib.crc32(f"loop/{case}/{reading_name}".encode()))
    p = random_point(rng, plant, N)
    if reading.saturate_input:
        p["umin"], p["umax"] = 0.2 * p["umin"], 0.2 * p["umax"]
    x, u0 = p["x"], np.zeros(plant.nu)
    path.reset(x, u0, alpha)
    hand = HandLaw(plant, N, reading, x, u0, alpha)
    saturated = 0
    for k in range(8):
        w_tilde = p["w_tilde"] if k % 2 else p["w_tilde"][::-1].copy()
        data = (x, w_tilde, p["ymin"], p["ymax"], p["umin"], p["umax"])
        history = (hand.y_prev, *hand.u)
        want = hand.step(*data)
        u = path.compute(*data)
        assert u is path.u
        for name in ("u", "u_unsaturated", "K_N", "q", "r"):
            assert_close(getattr(path, name), want[name])
        old = slow.step(x, *history, w_tilde, *data[2:], alpha)
        for got, ref in zip((path.u_unsaturated, path.K_N, path.q, path.r), old, strict=True):
            assert_close(got, ref)
        for got, ref in zip(
            (path.y_prev, path.u_km1, path.u_km2, path.u_km3), (hand.y_prev, *hand.u), strict=True
        ):
            assert_close(got, ref)
        saturated += int(not np.array_equal(path.u, path.u_unsaturated))
        x = plant.A @ x + plant.B @ u
    assert np.all(np.isfinite(x))
    if reading.saturate_input:
        assert saturated > 0, "the loop never saturated: tighten the bounds"
    else:
        assert saturated == 0


def test_history_shifts_by_hand(cache_dir) -> None:
    # Three steps from rest. The history each step reads, derived by hand, is in the
    # input vector before the step and gives the weights it returns (eqs. 18-21).
    plant, N, alpha = CASES["tape_transport-N10"]()
    reading = replace(READINGS["bounded"][0], arithmetic="double")  # q, r blocks: the weights
    path = CompiledPath(plant, N, reading, cache_dir)
    weights = weights_function(plant.nr, plant.nu, reading)
    rng = np.random.default_rng(11)
    p0, p1, p2, p3 = (random_point(rng, plant, N) for _ in range(4))
    bounds = [p0[k] for k in ("ymin", "ymax", "umin", "umax")]
    C, u0 = plant.C, p0["u_km2"]

    def read_by_next_step(y_prev, u_km1, u_km2, u_km3) -> None:
        views = (path.y_prev, path.u_km1, path.u_km2, path.u_km3)
        np.testing.assert_allclose(views[0], y_prev, rtol=1e-14, atol=1e-15)
        for view, value in zip(views[1:], (u_km1, u_km2, u_km3), strict=True):
            np.testing.assert_array_equal(view, value)

    def step(p, y_prev, u_km1, u_km2, u_km3) -> np.ndarray:
        u = path.compute(p["x"], p["w_tilde"], *bounds).copy()
        args = (C @ p["x"], y_prev, u_km1, u_km2, u_km3, p["w_tilde"][0], *bounds, alpha)
        q, r = (np.asarray(v).reshape(-1) for v in weights(*args))
        np.testing.assert_allclose(path.q, q, rtol=1e-12)
        np.testing.assert_allclose(path.r, r, rtol=1e-12)
        return u

    path.reset(p0["x"], u0, alpha)
    assert path.alpha == alpha
    read_by_next_step(C @ p0["x"], u0, u0, u0)  # at rest
    u1 = step(p1, C @ p0["x"], u0, u0, u0)
    read_by_next_step(C @ p1["x"], u1, u0, u0)
    u2 = step(p2, C @ p1["x"], u1, u0, u0)
    read_by_next_step(C @ p2["x"], u2, u1, u0)
    u3 = step(p3, C @ p2["x"], u2, u1, u0)
    read_by_next_step(C @ p3["x"], u3, u2, u1)
    assert not np.array_equal(u1, u2) and not np.array_equal(u2, u3)


def test_saturation_in_c_matches_np_clip(cache_dir) -> None:
    plant, N, alpha = CASES["boeing747_lateral-N20"]()
    path = CompiledPath(plant, N, READINGS["bounded"][0], cache_dir)
    rng = np.random.default_rng(12)
    inside = clipped = 0
    for _ in range(40):
        p = random_point(rng, plant, N)
        scale = rng.uniform(0.001, 1.0)  # narrower input bounds: more steps saturate
        p["umin"], p["umax"] = scale * p["umin"], scale * p["umax"]
        path.reset(p["x"], p["u_km2"], alpha)
        path.compute(*step_data(p))
        want = np.clip(path.u_unsaturated, p["umin"], p["umax"])
        np.testing.assert_array_equal(path.u, want)
        hit = path.u_unsaturated != want
        clipped, inside = clipped + int(hit.sum()), inside + int((~hit).sum())
    assert clipped > 0 and inside > 0
    p["x"] = np.full(plant.n, np.nan)  # a NaN input stays NaN, as in np.clip
    path.compute(*step_data(p))
    assert np.all(np.isnan(path.u_unsaturated)) and np.all(np.isnan(path.u))
    # without saturate_input the applied input is the unsaturated one
    unsaturated = CompiledPath(plant, N, READINGS["guarded"][0], cache_dir)
    p = random_point(rng, plant, N)
    p["umin"], p["umax"] = 0.001 * p["umin"], 0.001 * p["umax"]
    unsaturated.reset(p["x"], p["u_km2"], alpha)
    unsaturated.compute(*step_data(p))
    np.testing.assert_array_equal(unsaturated.u, unsaturated.u_unsaturated)
    assert np.any(unsaturated.u > p["umax"]) or np.any(unsaturated.u < p["umin"])


def test_clip_edge_values() -> None:
    from mpcbench.fastpaths.compiled import _clip

    u, lo, hi = ca.SX.sym("u"), ca.SX.sym("lo"), ca.SX.sym("hi")
    clip = ca.Function("clip", [u, lo, hi], [_clip(u, lo, hi)])
    inf, nan = np.inf, np.nan
    cases = [(0.5, 0, 1), (-2, -1, 1), (3, -1, 1), (-1, -1, 1), (1, -1, 1), (nan, -1, 1)]
    cases += [(inf, -1, 1), (-inf, -1, 1), (0.5, 1, 0), (2, -inf, inf), (-0.0, -1, 1)]
    for case in cases:
        np.testing.assert_array_equal(float(clip(*case)), np.clip(*case))


def test_set_last_input_changes_the_next_history(cache_dir) -> None:
    plant, N, alpha = CASES["boeing747_lateral-N20"]()
    reading = READINGS["bounded"][0]
    path = CompiledPath(plant, N, reading, cache_dir)
    rng = np.random.default_rng(13)
    p1, p2, p3 = (random_point(rng, plant, N) for _ in range(3))
    u0 = p1["u_km2"]
    path.reset(p1["x"], u0, alpha)
    hand = HandLaw(plant, N, reading, p1["x"], u0, alpha)
    computed = path.compute(*step_data(p1)).copy()
    hand.step(*step_data(p1))
    fallback = 0.5 * (p1["umin"] + p1["umax"])  # the caller applies another input
    path.set_last_input(fallback)
    hand.u[0] = fallback
    np.testing.assert_array_equal(path.u_km1, fallback)
    np.testing.assert_array_equal(path.u, computed)  # the step's results are unchanged
    np.testing.assert_array_equal(path.u_km2, u0)
    want = hand.step(*step_data(p2))
    path.compute(*step_data(p2))
    for name in ("u", "u_unsaturated", "K_N", "q", "r"):
        assert_close(getattr(path, name), want[name])
    np.testing.assert_array_equal(path.u_km2, fallback)
    want = hand.step(*step_data(p3))
    path.compute(*step_data(p3))
    np.testing.assert_array_equal(path.u_km3, fallback)
    assert_close(path.q, want["q"])


def test_lean_views_layout_and_read_only(cache_dir) -> None:
    plant, N, alpha = CASES["boeing747_lateral-N20"]()
    path = CompiledPath(plant, N, READINGS["bounded"][0], cache_dir)
    assert list(path.input_slices) == list(INPUT_LAYOUT)
    assert list(path.output_slices) == list(OUTPUT_LAYOUT)
    assert path.input_vector.size == path.function.nnz_in(0)
    assert path.output_vector.size == path.function.nnz_out(0)
    rng = np.random.default_rng(14)
    p, other = random_point(rng, plant, N), random_point(rng, plant, N)
    path.reset(p["x"], p["u_km2"], alpha)
    u = path.compute(p["x"], p["w_tilde"].reshape(-1), *step_data(p)[2:])  # stacked w~
    views = {name: getattr(path, name) for name in ("u", "K_N", "q", "r", "u_unsaturated")}
    copies = {name: view.copy() for name, view in views.items()}
    for name in ("y_prev", "u_km1", "u_km2", "u_km3", "input_vector", "output_vector"):
        views[name] = getattr(path, name)
    for view in views.values():
        assert not view.flags.writeable
    assert u is path.u and path.K_N.shape == (plant.nu, plant.n)
    s_in, s_out = path.input_slices, path.output_slices
    data = np.concatenate(
        [p[k].reshape(-1) for k in ("x", "w_tilde", "ymin", "ymax", "umin", "umax")]
    )
    np.testing.assert_array_equal(path.input_vector[: s_in["umax"].stop], data)
    K_block = path.output_vector[s_out["K_N"]]
    np.testing.assert_array_equal(path.K_N, K_block.reshape(plant.n, plant.nu).T)
    # the packed SX Function on the input vector as it was (history at rest, since
    # shifted by compute) reproduces the output vector
    z = path.input_vector.copy()
    rest = (plant.C @ p["x"], p["u_km2"], p["u_km2"], p["u_km2"])
    z[s_in["y_prev"].start : s_in["u_km3"].stop] = np.concatenate(rest)
    assert_close(path.output_vector, np.asarray(path.function(z)).reshape(-1))
    path.compute(*step_data(other))
    assert not np.array_equal(views["u"], copies["u"])  # the views follow the buffer
    assert not np.array_equal(views["K_N"], copies["K_N"])


def test_stage_calls_are_the_inlined_maths(cache_dir) -> None:
    # SX VM, every case: bit-identical packed outputs with and without the stage calls.
    for case, make in CASES.items():
        plant, N, alpha = make()
        reading = READINGS["bounded"][0]
        called = relaxed_step_function(plant, N, reading)
        inlined = relaxed_step_function(plant, N, reading, stage_calls=False)
        assert called.n_instructions() < inlined.n_instructions()
        rng = np.random.default_rng(zlib.crc32(f"stages/{case}".encode()))
        for _ in range(3):
            p = random_point(rng, plant, N)
            z = np.concatenate([*(np.reshape(p[k], -1) for k in INPUT_LAYOUT[:-1]), [alpha]])
            np.testing.assert_array_equal(np.asarray(called(z)), np.asarray(inlined(z)))
    # compiled (no FMA contraction, no reassociation), over a short closed loop: the
    # same output vectors
    plant, N, alpha = CASES["tape_transport-N10"]()
    reading = READINGS["bounded"][0]
    paths = [CompiledPath(plant, N, reading, cache_dir, stage_calls=s) for s in (True, False)]
    assert paths[0].source_chars < paths[1].source_chars
    p = random_point(np.random.default_rng(15), plant, N)
    x = p["x"]
    for path in paths:
        path.reset(x, p["u_km2"], alpha)
    for _ in range(5):
        u = [path.compute(x, *step_data(p)[1:]).copy() for path in paths]
        np.testing.assert_array_equal(paths[0].output_vector, paths[1].output_vector)
        x = plant.A @ x + plant.B @ u[0]


def test_a_non_finite_compiled_step_is_solved_by_the_dense_path(monkeypatch) -> None:
    # Fault injection on the real compiled library: at step 5 its input comes back NaN
    # with finite weights (what a failed Cholesky in C gives). The step must be solved
    # again (exact arithmetic: by the stiff solver; double: the dense path; flagged
    # 'ill-conditioned') and the loop must go on as if the C had
    # answered: the problem is well conditioned there, so the two answers agree, and the
    # whole closed loop equals the unfaulted compiled one. Reference: the same run
    # without the fault.
    study = load_study(Path(__file__).resolve().parent.parent / "studies" / "paper_tape.toml")
    scenario = next(s for s in study.scenarios if s.name == "fig2")
    plant, reading = study.plant, READINGS["bounded"][0]
    clean = simulate(
        plant, scenario, Judged(RelaxedMPC(plant, 10, 3.7, reading, path="compiled"), plant)
    )
    law = Judged(RelaxedMPC(plant, 10, 3.7, reading, path="compiled"), plant)
    library = law._path._path  # the CompiledPath behind the relaxed path
    real, calls = library.compute_stacked, []

    def faulty(*args):  # type: ignore[no-untyped-def]
        u = real(*args)
        calls.append(None)
        if len(calls) == 6:  # step 5 (reset does not call compute)
            library._out[library.output_slices["u"]] = np.nan
        return u

    monkeypatch.setattr(library, "compute_stacked", faulty)
    faulted = simulate(plant, scenario, law)
    assert faulted.status[5] == "ill-conditioned" and faulted.status.count("ill-conditioned") == 1
    assert faulted.run_status == clean.run_status and "law-failed" not in faulted.status
    np.testing.assert_allclose(faulted.u, clean.u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(faulted.sn, clean.sn, rtol=0, atol=1e-9)


def test_generated_c_does_not_grow_with_the_horizon() -> None:
    # The stage is one function chained in blocks: from N = 10 to N = 160 the C keeps at
    # most 2 * STAGE_BLOCK - 1 stage call sites (one block plus a remainder) and grows
    # only by the preview's index table and the fold's levels. Before, with one call site
    # per stage, the 747's C went from 35 KB to 196 KB over the same horizons.
    plant, reading = get_plant("boeing747_lateral"), READINGS["bounded"][0]
    sources = {N: generate_source(relaxed_step_function(plant, N, reading)) for N in (10, 40, 160)}
    for source in sources.values():
        assert 1 <= source.count("= relaxed_stage(") <= 2 * STAGE_BLOCK - 1
    assert len(sources[160]) < 1.3 * len(sources[10])


def test_folded_blocks_are_the_inlined_maths_at_a_long_horizon() -> None:
    # N = 40: four full blocks under the fold and a remainder, bit-identical in the SX VM
    # to the fully inlined recursion.
    plant, N, alpha = get_plant("boeing747_lateral"), 40, 4.5
    reading = READINGS["bounded"][0]
    called = relaxed_step_function(plant, N, reading)
    inlined = relaxed_step_function(plant, N, reading, stage_calls=False)
    rng = np.random.default_rng(40)
    p = random_point(rng, plant, N)
    z = np.concatenate([*(np.reshape(p[k], -1) for k in INPUT_LAYOUT[:-1]), [alpha]])
    np.testing.assert_array_equal(np.asarray(called(z)), np.asarray(inlined(z)))
