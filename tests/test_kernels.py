"""Müller 2003 kernels (ISO report eqs. 13-15): normalisation, gradients, Laplacians."""
import numpy as np
import pytest

from isoflow import kernels

H = 0.37
NAMES = ["poly6", "spiky", "viscosity"]


def radial_integral(name, h, n=20000):
    # 4 pi int_0^h W(r) r^2 dr by the midpoint rule
    r = (np.arange(n) + 0.5) * (h / n)
    pts = np.zeros((n, 3))
    pts[:, 0] = r
    w, _, _ = kernels.evaluate(name, pts, h)
    return float(np.sum(4 * np.pi * w.astype(np.float64) * r ** 2) * (h / n))


@pytest.mark.parametrize("name", NAMES)
def test_kernel_integrates_to_one(name):
    assert radial_integral(name, H) == pytest.approx(1.0, abs=2e-3)


@pytest.mark.parametrize("name", NAMES)
def test_kernel_vanishes_outside_support(name):
    pts = np.array([[H * 1.0001, 0, 0], [0, H * 2, 0], [H, H, H]])
    w, g, lap = kernels.evaluate(name, pts, H)
    assert np.all(w == 0) and np.all(g == 0) and np.all(lap == 0)


@pytest.mark.parametrize("name", NAMES)
def test_gradient_matches_finite_differences(name):
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pts = dirs * rng.uniform(0.2 * H, 0.9 * H, (64, 1))
    _, g, _ = kernels.evaluate(name, pts, H)
    eps = 1e-3 * H
    fd = np.zeros_like(pts)
    for d in range(3):
        e = np.zeros(3)
        e[d] = eps
        wp, _, _ = kernels.evaluate(name, pts + e, H)
        wm, _, _ = kernels.evaluate(name, pts - e, H)
        fd[:, d] = (wp.astype(np.float64) - wm) / (2 * eps)
    scale = np.abs(g).max()
    assert np.max(np.abs(fd - g)) < 2e-3 * scale


@pytest.mark.parametrize("name", NAMES)
def test_laplacian_matches_finite_differences(name):
    rng = np.random.default_rng(4)
    dirs = rng.normal(size=(32, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pts = (dirs * rng.uniform(0.3 * H, 0.85 * H, (32, 1))).astype(np.float64)
    _, g0, lap = kernels.evaluate(name, pts, H)
    eps = 2e-3 * H
    fd = np.zeros(len(pts))
    for d in range(3):  # divergence of the analytic gradient
        e = np.zeros(3)
        e[d] = eps
        _, gp, _ = kernels.evaluate(name, pts + e, H)
        _, gm, _ = kernels.evaluate(name, pts - e, H)
        fd += (gp[:, d].astype(np.float64) - gm[:, d]) / (2 * eps)
    scale = np.abs(lap).max()
    assert np.max(np.abs(fd - lap)) < 5e-3 * scale


def test_viscosity_laplacian_is_seed_formula():
    r = np.array([[0.1, 0, 0], [0.25, 0, 0]])
    _, _, lap = kernels.evaluate("viscosity", r, H)
    expect = 45 / (np.pi * H ** 6) * (H - r[:, 0])
    assert lap == pytest.approx(expect, rel=1e-5)


def test_poly6_self_density_factor_of_the_appendix():
    # ISO report appendix: myKernel = 1.5667 / h^3
    assert kernels.poly6_at_zero(1.0) == pytest.approx(1.5667, abs=1e-4)
    w, _, _ = kernels.evaluate("poly6", np.zeros((1, 3)), H)
    assert w[0] == pytest.approx(kernels.poly6_at_zero(H), rel=1e-5)
