"""The compiled relaxed step against the weights Function and an independent dense eq. 14.

The dense reference is built here from prediction_matrices (H, F1 and f of eq. 13 for
diagonal weights), sharing no code with the Riccati recursion it checks.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from reference import random_plant
from test_formulation import make_plant

from mpcbench.fastpaths.compiled import CompiledPath, CompilerUnavailable, find_compiler
from mpcbench.formulations.relaxed import READINGS, reading_from_spec, weights_function
from mpcbench.model import Plant, prediction_matrices
from plants import get_plant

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


@pytest.mark.parametrize("reading_name", READING_NAMES)
@pytest.mark.parametrize("case", list(CASES))
def test_compiled_step_equals_weights_and_dense_closed_form(
    case: str, reading_name: str, cache_dir
) -> None:
    plant, N, alpha = CASES[case]()
    reading = reading_from_spec(reading_name)
    path = CompiledPath(plant, N, reading, cache_dir)
    weights = weights_function(plant.nr, plant.nu, reading)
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


def test_unwritable_cache_raises_compiler_unavailable(tmp_path) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    plant, N, _ = CASES["tape_transport-N10"]()
    with pytest.raises(CompilerUnavailable, match="cannot build"):
        CompiledPath(plant, N, READINGS["bounded"][0], blocker / "cache")
