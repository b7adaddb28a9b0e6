"""The fused C++ LM kernels (pureacl.model.lm_fast) against the PyTorch reference path, in float64.

Every test here runs the same function twice, once with ``LMSettings.backend='torch'`` (the
reference) and once with ``'cpp'``; the kernels are built on first use (about a minute, cached)
and the tests skip where they cannot be built (no compiler).
"""

import dataclasses
import math

import pytest
import torch

from pureacl.geometry import OrthoCamera
from pureacl.model import lm_fast
from pureacl.model.optimizer import (
    LevelProblem,
    LMSettings,
    ReducedSystem,
    basin_search,
    covariance,
    grid_costs,
    make_sat_level,
    optimize_level,
    pose_grid,
    pose_grid_shape,
)


def settings(backend: str, **kw) -> LMSettings:
    return dataclasses.replace(LMSettings(), backend=backend, **kw)


def sat_cams(B: int, stride: int, dtype=torch.float64) -> OrthoCamera:
    cam = OrthoCamera.centred(256, 256, 0.32, 0.0, 0.0, dtype=dtype).scale(1 / stride)
    return OrthoCamera(cam.data.expand(B, 7).clone())


def random_problem(B: int, P: int, D: int, stride: int, seed: int, grad_mode: str = "central") -> LevelProblem:
    """Random smooth-ish maps and random ground features and weights: a rough, generic cost
    with points partly outside the map and some invalid ones."""
    g = torch.Generator().manual_seed(seed)
    cam = sat_cams(B, stride)
    h = int(cam.size[0, 1])
    feat = torch.nn.functional.avg_pool2d(torch.randn(B, D, h, h, generator=g, dtype=torch.float64), 3, 1, 1)
    V = torch.rand(B, h, h, generator=g, dtype=torch.float64)
    O = torch.rand(B, h, h, generator=g, dtype=torch.float64)
    x = torch.rand(B, P, generator=g, dtype=torch.float64) * 45 + 2
    y = torch.rand(B, P, generator=g, dtype=torch.float64) * 60 - 30
    p3D = torch.stack([x, y, torch.full_like(x, 1.65)], -1)
    valid = torch.rand(B, P, generator=g) > 0.1
    f = torch.randn(B, P, D, generator=g, dtype=torch.float64) * 0.3
    w = torch.rand(B, P, generator=g, dtype=torch.float64)
    return LevelProblem(p3D, valid, f, w, make_sat_level(feat, V, O, cam, grad_mode))


def initial_poses(B: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.cat([torch.rand(B, 2, generator=g, dtype=torch.float64) * 8 - 4,
                      torch.rand(B, 1, generator=g, dtype=torch.float64) * 0.6 - 0.3], -1)


@pytest.mark.parametrize("robust", ["cauchy", "l2", "huber"])
@pytest.mark.parametrize("early_stop", [False, True])
def test_level_equals_reference_on_random_problems(kernels, robust, early_stop):
    for seed, stride in ((0, 8), (1, 4), (2, 2)):
        prob = random_problem(3, 256, 16, stride, seed)
        T0 = initial_poses(3, seed)
        out = {}
        for backend in ("torch", "cpp"):
            st = settings(backend, robust=robust, early_stop=early_stop, tol_translation=1e-3, tol_yaw=1e-4)
            with torch.inference_mode():
                out[backend] = optimize_level(prob, T0, 20, 0.01, st)
        (T_ref, its_ref, conv_ref), (T, its, conv) = out["torch"], out["cpp"]
        assert torch.allclose(T, T_ref, rtol=0, atol=1e-9), (T - T_ref).abs().max()
        assert torch.equal(its, its_ref) and torch.equal(conv, conv_ref)
        assert (T != T0).any()


def test_level_equals_reference_on_a_known_field(kernels, build, float64):
    T_gt = torch.tensor([[1.0, -2.0, 0.3], [-0.5, 0.7, -1.2]])
    prob = build.known_problem(T_gt, sat_cams(2, 4), 12.0, P=200)
    T0 = T_gt + torch.tensor([[2.0, -1.5, 0.1], [-1.0, 2.0, -0.12]])
    res = {}
    for backend in ("torch", "cpp"):
        with torch.no_grad():
            res[backend] = optimize_level(prob, T0, 20, 0.01, settings(backend, early_stop=True))
    assert torch.allclose(res["cpp"][0], res["torch"][0], rtol=0, atol=1e-10)
    assert torch.equal(res["cpp"][1], res["torch"][1]) and torch.equal(res["cpp"][2], res["torch"][2])
    assert (res["cpp"][0] - T_gt).abs().max() < 1e-3


def test_level_in_float32_equals_reference(kernels, build):
    """Float maps with D = 16 take the kernel's vectorised Gram sums: the same LM to float rounding."""
    T_gt = torch.tensor([[1.0, -2.0, 0.3], [-0.5, 0.7, -1.2]])
    cam = OrthoCamera(sat_cams(2, 4).data.float())
    prob = build.known_problem(T_gt, cam, 12.0, D=16, P=300)
    T0 = T_gt + torch.tensor([[2.0, -1.5, 0.1], [-1.0, 2.0, -0.12]])
    res = {}
    for backend in ("torch", "cpp"):
        with torch.no_grad():
            res[backend] = optimize_level(prob, T0, 20, 0.01, settings(backend, early_stop=False))
    assert res["cpp"][0].dtype == torch.float32
    assert torch.allclose(res["cpp"][0], res["torch"][0], rtol=0, atol=2e-5), (res["cpp"][0] - res["torch"][0])
    assert (res["cpp"][0] - T_gt).abs().max() < 1e-3


def test_failed_and_starved_samples_take_no_step(kernels):
    prob = random_problem(3, 64, 8, 4, 5)
    prob.valid[1] = False  # no points
    prob.valid[2, 3:] = False  # 3 points < min_points
    T0 = initial_poses(3, 5)
    for backend in ("torch", "cpp"):
        with torch.inference_mode():
            T, its, conv = optimize_level(prob, T0, 5, 0.01, settings(backend))
        assert torch.equal(T[1:], T0[1:]) and its[1:].eq(0).all() and not conv[1:].any()


def test_sums_equal_the_reduced_system(kernels):
    prob = random_problem(2, 300, 16, 4, 7)
    T = initial_poses(2, 7)
    g_ref, H_ref, n_ref = ReducedSystem(prob, "cauchy", 0.25)(T)
    with torch.no_grad():
        H, g, _, _, n = lm_fast.system(kernels, prob, T, settings("cpp"))
    assert torch.allclose(H, H_ref, rtol=1e-10, atol=1e-10) and torch.allclose(g, g_ref, rtol=1e-10, atol=1e-12)
    assert torch.equal(n, n_ref)


@pytest.mark.parametrize("robust", ["cauchy", "l2", "huber"])
def test_covariance_equals_reference(kernels, robust):
    prob = random_problem(3, 256, 16, 2, 11)
    T = initial_poses(3, 11)
    out = {}
    for backend in ("torch", "cpp"):
        with torch.no_grad():
            out[backend] = covariance(prob, T, settings(backend, robust=robust))
    (cov_ref, cost_ref, n_ref), (cov, cost, n) = out["torch"], out["cpp"]
    assert torch.isfinite(cov).all()
    assert torch.allclose(cov, cov_ref, rtol=1e-9, atol=1e-14)
    assert torch.allclose(cost, cost_ref, rtol=1e-12) and torch.equal(n, n_ref)


@pytest.mark.parametrize("grad_mode", ["central", "bilinear"])
@pytest.mark.parametrize("robust", ["cauchy", "huber"])
def test_grid_costs_equal_reference(kernels, grad_mode, robust):
    prob = random_problem(2, 128, 16, 8, 13, grad_mode)
    poses = pose_grid(initial_poses(2, 13), 20.0, 1.5, 0.26, 0.052)  # partly off the map
    out = {}
    for backend in ("torch", "cpp"):
        with torch.no_grad():
            out[backend] = grid_costs(prob, poses, settings(backend, robust=robust))
    assert torch.allclose(out["cpp"][0], out["torch"][0], rtol=1e-11, atol=1e-14)
    assert torch.equal(out["cpp"][1], out["torch"][1]) and out["cpp"][1].min() < out["cpp"][1].max()


@pytest.mark.parametrize("grad_mode", ["central", "bilinear"])
@pytest.mark.parametrize("robust", ["cauchy", "huber"])
def test_grid_costs_on_the_product_grid_equal_reference(kernels, grad_mode, robust):
    """The product-grid path (pose_grid's shape given) against the PyTorch path and the general kernel path."""
    prob = random_problem(2, 128, 16, 8, 23, grad_mode)
    spec = (20.0, 1.5, 0.26, 0.052)                                   # partly off the map
    poses, shape = pose_grid(initial_poses(2, 23), *spec), pose_grid_shape(*spec)
    with torch.no_grad():
        ref = grid_costs(prob, poses, settings("torch", robust=robust))
        general = grid_costs(prob, poses, settings("cpp", robust=robust))
        product = grid_costs(prob, poses, settings("cpp", robust=robust), shape)
    for c, n in (general, product):
        assert torch.allclose(c, ref[0], rtol=1e-11, atol=1e-14) and torch.equal(n, ref[1])
    assert ref[1].min() < ref[1].max()


def test_grid_costs_in_float32_equal_reference(kernels):
    """Float maps take the float log1p of the Cauchy cost: equal to the PyTorch path to float rounding."""
    p64 = random_problem(2, 128, 16, 8, 31)
    sat = p64.sat
    f32 = lambda t: t.float()  # noqa: E731
    prob = LevelProblem(f32(p64.p3D_body), p64.valid, f32(p64.f_grd), f32(p64.w_grd),
                        type(sat)(f32(sat.maps), OrthoCamera(f32(sat.camera.data)), sat.dim, sat.grad_mode))
    spec = (20.0, 1.5, 0.26, 0.052)
    poses = pose_grid(initial_poses(2, 31).float(), *spec)
    with torch.no_grad():
        ref = grid_costs(prob, poses, settings("torch"))
        for shape in (None, pose_grid_shape(*spec)):
            cost, n = grid_costs(prob, poses, settings("cpp"), shape)
            assert cost.dtype == torch.float32 and torch.equal(n, ref[1])
            assert torch.allclose(cost, ref[0], rtol=2e-6, atol=1e-9)


def test_grid_costs_refuse_poses_that_are_not_the_stated_grid(kernels):
    prob = random_problem(1, 32, 8, 8, 29)
    spec = (3.0, 1.5, 0.1, 0.05)
    poses = pose_grid(initial_poses(1, 29), *spec)
    with torch.no_grad(), pytest.raises(RuntimeError, match="product grid"):
        grid_costs(prob, poses[..., [1, 0, 2]], settings("cpp"), pose_grid_shape(*spec))   # x varies with j


def test_basin_search_equals_reference(kernels):
    prob = random_problem(2, 256, 16, 8, 17)
    res = {}
    for backend in ("torch", "cpp"):
        with torch.inference_mode():
            res[backend] = basin_search(prob, initial_poses(2, 17), settings(backend), yaw_rad=math.radians(15))
    a, b = res["cpp"], res["torch"]
    assert torch.equal(a.T_best, b.T_best)
    for x, y in ((a.costs, b.costs), (a.margin, b.margin), (a.cov, b.cov)):
        assert torch.allclose(x, y, rtol=1e-10, atol=1e-14)


def test_gradients_keep_the_pytorch_path(kernels):
    """With autograd recording, optimize_level never calls the kernels and stays differentiable."""
    prob = random_problem(1, 64, 8, 4, 19)
    prob.f_grd.requires_grad_()
    T, _, _ = optimize_level(prob, initial_poses(1, 19), 3, 0.01, settings("cpp"))
    assert T.requires_grad
    (grad,) = torch.autograd.grad(T.sum(), prob.f_grd)
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0


def test_backend_switch(monkeypatch):
    monkeypatch.setenv("PUREACL_LM_BACKEND", "torch")
    assert lm_fast.resolve("auto") == "torch" and lm_fast.resolve("cpp") == "cpp"
    prob = random_problem(1, 16, 4, 8, 0)
    with torch.no_grad():
        assert lm_fast.kernels_for(prob, settings("auto")) is None
    with pytest.raises(ValueError):
        lm_fast.resolve("fortran")


def test_model_forward_equals_reference(kernels, build, float64):
    """A whole forward pass of a float64 model (basin search on): poses, covariances, quality."""
    from pureacl.model import PureACL

    torch.manual_seed(0)
    model = PureACL({"optimizer": {"basin": {"enabled": True}}}).double().eval()
    batch = build.make_batch(B=2, N=1, seed=3, dtype=torch.float64)
    out = {}
    for backend in ("torch", "cpp"):
        model.conf["optimizer"]["backend"] = backend
        with torch.inference_mode():
            out[backend] = model(batch)
    a, b = out["cpp"], out["torch"]
    for Ta, Tb in zip(a["T_levels"], b["T_levels"]):
        assert torch.allclose(Ta.data, Tb.data, rtol=0, atol=1e-9)
    assert torch.allclose(a["cov_map"], b["cov_map"], rtol=1e-7, atol=1e-12)
    assert torch.equal(a["basin"].T_best, b["basin"].T_best)
    for k in ("iterations", "converged", "num_points"):
        assert torch.equal(a["quality"][k], b["quality"][k]), k
    assert torch.allclose(a["quality"]["cost"], b["quality"]["cost"], rtol=1e-10)


def test_failed_build_falls_back_to_pytorch(monkeypatch, caplog):
    """No compiler: one warning, the PyTorch path under ``auto``, an error under ``cpp``."""
    import torch.utils.cpp_extension as cpp_extension

    def broken_load(*args, **kwargs):
        raise RuntimeError("g++: command not found")

    monkeypatch.setattr(cpp_extension, "load", broken_load)
    monkeypatch.setattr(lm_fast, "_state", {"module": None, "error": None})
    monkeypatch.delenv("PUREACL_LM_BACKEND", raising=False)
    prob = random_problem(1, 32, 4, 8, 1)
    T0 = initial_poses(1, 1)
    with caplog.at_level("WARNING", logger="pureacl.model.lm_fast"), torch.inference_mode():
        T, _, _ = optimize_level(prob, T0, 5, 0.01, settings("auto"))
        T_ref, _, _ = optimize_level(prob, T0, 5, 0.01, settings("torch"))
        assert lm_fast.kernels_for(prob, settings("auto")) is None
        with pytest.raises(RuntimeError, match="could not be built"):
            optimize_level(prob, T0, 5, 0.01, settings("cpp"))
    assert torch.equal(T, T_ref)
    assert sum("unavailable" in r.message for r in caplog.records) == 1
