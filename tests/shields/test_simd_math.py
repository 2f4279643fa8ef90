"""shields.simd_math (the field kernel's exp, log, asinh, sinh, cosh) against numpy's libm,
on the ranges the field kernel uses: within a few ulp, relative, everywhere."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from shields import simd_math as sm

ULP = np.finfo(float).eps  # 2.2e-16, the spacing at 1


@njit(cache=True)
def _map(fn_id: int, x: np.ndarray) -> np.ndarray:
    out = np.empty((2, x.size))
    for k in range(x.size):
        if fn_id == 0:
            out[0, k] = sm.exp(x[k])
        elif fn_id == 1:
            out[0, k] = sm.log(x[k])
        elif fn_id == 2:
            out[0, k] = sm.asinh(x[k])
        else:
            out[0, k], out[1, k] = sm.sinh_cosh(x[k])
    return out


def _grid(rng: np.random.Generator, lo: float, hi: float, n: int = 20000) -> np.ndarray:
    return np.concatenate((np.linspace(lo, hi, n), rng.uniform(lo, hi, n)))


def _symmetric_log_grid(rng: np.random.Generator, lo: float, hi: float) -> np.ndarray:
    mag = 10.0 ** _grid(rng, np.log10(lo), np.log10(hi))
    return np.concatenate((mag, -mag, [0.0]))


def assert_ulps(got: np.ndarray, want: np.ndarray, ulps: float) -> None:
    err = np.abs(got - want) / np.maximum(np.abs(want), np.finfo(float).tiny)
    assert err.max() <= ulps * ULP, (err.max() / ULP, np.argmax(err))


def test_exp() -> None:
    rng = np.random.default_rng(0)
    x = np.concatenate((_grid(rng, -700.0, 700.0), _grid(rng, -1.0, 1.0),
                        _symmetric_log_grid(rng, 1e-300, 1.0)))
    assert_ulps(_map(0, x)[0], np.exp(x), 3.0)


def test_log() -> None:
    rng = np.random.default_rng(1)
    x = np.concatenate((10.0 ** _grid(rng, -300.0, 300.0), _grid(rng, 0.5, 2.0),
                        1.0 + _symmetric_log_grid(rng, 1e-16, 1e-3)))
    got, want = _map(1, x)[0], np.log(x)
    near_one = np.abs(x - 1.0) < 1e-3  # log(1 + h) ~ h: hold the absolute error to h's
    assert_ulps(got[~near_one], want[~near_one], 2.0)
    assert np.abs(got[near_one] - want[near_one]).max() <= 2.0 * ULP * 1e-3


@pytest.mark.parametrize(("lo", "hi"), [(1e-300, 1e-8), (1e-8, 2.0), (2.0, 1e150)])
def test_asinh(lo: float, hi: float) -> None:
    x = _symmetric_log_grid(np.random.default_rng(2), lo, hi)
    assert_ulps(_map(2, x)[0], np.arcsinh(x), 3.0)


def test_sinh_cosh() -> None:
    rng = np.random.default_rng(3)
    x = np.concatenate((_grid(rng, -700.0, 700.0), _symmetric_log_grid(rng, 1e-300, 2.0)))
    out = _map(3, x)
    assert_ulps(out[0], np.sinh(x), 3.0)
    assert_ulps(out[1], np.cosh(x), 3.0)
