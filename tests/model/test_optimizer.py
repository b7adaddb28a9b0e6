"""RPRB: analytic Jacobians, convergence on a known field, the 3x3 vs 6x6-then-zero step."""

import math

import torch

from pureacl.geometry import OrthoCamera, Pose2
from pureacl.model.keypoints import sample_maps
from pureacl.model.optimizer import (
    LMSettings,
    cov_map_to_body,
    covariance,
    lm_step,
    normal_equations,
    optimize_level,
    residuals,
    sample_bilinear_with_grad,
)


def sat_cams(B, stride, dtype):
    cam = OrthoCamera.centred(256, 256, 0.32, 0.0, 0.0, dtype=dtype).scale(1 / stride)
    return OrthoCamera(cam.data.expand(B, 7).clone())


def test_bilinear_gradient_matches_autograd(float64):
    g = torch.Generator().manual_seed(1)
    maps = torch.randn(2, 5, 9, 11, generator=g)
    p2D = (torch.rand(2, 30, 2, generator=g) * torch.tensor([9.0, 7.0]) + 0.5).requires_grad_()
    val, J = sample_bilinear_with_grad(maps, p2D)
    assert torch.allclose(val, sample_maps(maps, p2D), atol=1e-12)
    for c in range(5):
        (grad,) = torch.autograd.grad(sample_maps(maps, p2D)[..., c].sum(), p2D)
        assert torch.allclose(J[..., c, :], grad, atol=1e-10)


def test_residual_jacobian_matches_autograd_bilinear(float64, build):
    T_gt = torch.tensor([[1.0, -2.0, 0.3], [-0.5, 0.7, -1.2]])
    prob = build.known_problem(T_gt, sat_cams(2, 4, torch.float64), 12.0, P=40, grad_mode="bilinear")
    T = T_gt + torch.tensor([0.37, -0.21, 0.05])
    _, J, w = residuals(prob, T)

    def r_of(T_):
        return residuals(prob, T_, jacobians=False)[0]

    J_auto = torch.autograd.functional.jacobian(r_of, T, vectorize=True)  # [B, P, D, B, 3]
    J_auto = torch.stack([J_auto[b, :, :, b] for b in range(2)])
    assert (w > 0).all()
    assert torch.allclose(J, J_auto, atol=1e-9)


def test_residual_jacobian_central_exact_on_linear_field(float64, build):
    """Central differences are exact on a field linear in position (away from the border)."""
    T_gt = torch.tensor([[0.5, 0.2, 0.1]])
    prob = build.known_problem(T_gt, sat_cams(1, 2, torch.float64), 30.0, P=40, grad_mode="central", linear=True)
    T = T_gt + torch.tensor([0.3, 0.4, -0.02])
    _, J, _ = residuals(prob, T)
    J_auto = torch.autograd.functional.jacobian(lambda T_: residuals(prob, T_, jacobians=False)[0], T,
                                                vectorize=True)[:, :, :, 0]
    assert torch.allclose(J, J_auto, atol=1e-8)


def test_lm_converges_on_known_field(build):
    """From +-5 m / +-15 deg to < 1 cm and < 0.01 deg over three levels, batched."""
    g = torch.Generator().manual_seed(3)
    B = 8
    T_gt = torch.cat([torch.rand(B, 2, generator=g) * 2 - 1, torch.rand(B, 1, generator=g) * 2 - 1], -1)
    corners = torch.tensor([[5, 5, 15], [-5, 5, -15], [5, -5, -15], [-5, -5, 15]], dtype=torch.float32)
    offs = torch.cat([corners, (torch.rand(B - 4, 3, generator=g) * 2 - 1) * torch.tensor([5.0, 5.0, 15.0])])
    T = T_gt + offs * torch.tensor([1.0, 1.0, math.pi / 180])
    st = LMSettings(early_stop=True)
    for stride, wl in ((8, 60.0), (4, 25.0), (2, 10.0)):
        prob = build.known_problem(T_gt, sat_cams(B, stride, torch.float32), wl, D=16, P=256, seed=stride)
        T, its, conv = optimize_level(prob, T, 20, 0.01, st)
    err_t = (T[:, :2] - T_gt[:, :2]).norm(dim=-1)
    err_r = torch.rad2deg((T[:, 2] - T_gt[:, 2]).abs())
    assert (err_t < 0.01).all(), err_t
    assert (err_r < 0.01).all(), err_r
    assert conv.all()


def reference_step_6dof_zeroed(prob, T, lam, h=1.65):
    """The official-code style step: 6-DoF increment (t, omega) about the camera centre in body
    axes, solve the damped 6x6 system, then zero tz, roll and pitch."""
    r, _, w = residuals(prob, T, jacobians=False)
    sat = prob.sat
    D = sat.dim
    from pureacl.geometry import project_ground_to_sat

    p2D = project_ground_to_sat(Pose2(T), prob.p3D_body, sat.camera)
    s = sample_maps(sat.maps, p2D)
    J_F_p2D = torch.stack([s[..., D:2 * D], s[..., 2 * D:3 * D]], -1)  # [B, P, D, 2]
    q = prob.p3D_body - torch.tensor([0.0, 0.0, -h])  # points relative to the camera centre
    zero, one = torch.zeros_like(q[..., 0]), torch.ones_like(q[..., 0])
    # rows x, y of [I, -[q]x] (FRD body), then planar (x, -y)
    row_x = torch.stack([one, zero, zero, zero, q[..., 2], -q[..., 1]], -1)
    row_y = torch.stack([zero, one, zero, -q[..., 2], zero, q[..., 0]], -1)
    J_plane = torch.stack([row_x, -row_y], -2)  # [B, P, 2, 6]
    J_map = Pose2(T).R.unsqueeze(1) @ J_plane
    J_sat = sat.camera.J_world2image().unsqueeze(1) @ J_map
    J = J_F_p2D @ J_sat  # [B, P, D, 6]
    g, H = normal_equations(r, J, w)
    Hd = H + torch.diag_embed(lam * torch.diagonal(H, dim1=-2, dim2=-1) + 1e-9)
    d6 = -torch.linalg.solve(Hd, g)
    t_plane = torch.stack([d6[:, 0], -d6[:, 1]], -1)
    t_map = (Pose2(T).R @ t_plane.unsqueeze(-1)).squeeze(-1)
    return torch.cat([t_map, -d6[:, 5:6]], -1)  # tz, roll, pitch zeroed


def test_reduced_step_recovers_translation_where_6dof_zeroed_does_not(float64, build):
    T_gt = torch.tensor([[0.0, 0.0, 0.4]])
    prob = build.known_problem(T_gt, sat_cams(1, 4, torch.float64), 40.0, linear=True)
    offset = torch.tensor([[1.0, -0.6, 0.0]])
    T = T_gt + offset
    r, J, w = residuals(prob, T)
    g, H = normal_equations(r, J, w)
    d3, ok = lm_step(H, g, 1e-3)
    d6 = reference_step_6dof_zeroed(prob, T, 1e-3)
    frac3 = -(d3[0, :2] @ offset[0, :2]) / offset[0, :2].norm() ** 2
    frac6 = -(d6[0, :2] @ offset[0, :2]) / offset[0, :2].norm() ** 2
    assert ok.all()
    assert frac3 > 0.99, frac3
    assert frac6 < 0.7, frac6


def test_failed_factorisation_takes_no_step(build):
    T_gt = torch.zeros(2, 3)
    prob = build.known_problem(T_gt, sat_cams(2, 4, torch.float32), 20.0)
    prob.valid[1] = False  # sample 1 has no points: singular system
    T0 = T_gt + torch.tensor([1.0, 1.0, 0.05])
    T, its, _ = optimize_level(prob, T0, 5, 0.01, LMSettings())
    assert torch.isfinite(T).all()
    assert torch.equal(T[1], T0[1]) and its[1] == 0
    assert (T[0] - T_gt[0]).abs().max() < (T0[0] - T_gt[0]).abs().max()
    g, H = normal_equations(*residuals(prob, T0)[:1], torch.zeros(2, 1, 1, 3), torch.zeros(2, 1))
    delta, ok = lm_step(torch.zeros(2, 3, 3) - torch.eye(3), torch.ones(2, 3), 0.0)
    assert not ok.any() and torch.equal(delta, torch.zeros(2, 3))
    cov, _, n = covariance(prob, T0, LMSettings())
    assert torch.isinf(cov[1].diagonal()).all() and torch.isfinite(cov[0]).all() and n[1] == 0


def test_covariance_scales_with_noise_and_rotates_to_body(float64, build):
    T_gt = torch.tensor([[0.0, 0.0, 0.3]])
    prob = build.known_problem(T_gt, sat_cams(1, 4, torch.float64), 15.0, D=16)
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(prob.f_grd.shape, generator=g)
    st = LMSettings(robust="l2")
    covs = []
    for sigma in (0.01, 0.02):
        prob.f_grd = prob.f_grd + sigma * noise
        T, _, _ = optimize_level(prob, T_gt.clone(), 10, 1e-3, st)
        covs.append(covariance(prob, T, st)[0])
        prob.f_grd = prob.f_grd - sigma * noise
    ratio = covs[1].diagonal(dim1=-2, dim2=-1) / covs[0].diagonal(dim1=-2, dim2=-1)
    assert torch.allclose(ratio, torch.full_like(ratio, 4.0), rtol=0.15), ratio
    c = torch.diag(torch.tensor([4.0, 1.0, 0.1]))[None]
    body = cov_map_to_body(c, torch.tensor([math.pi / 2]))  # heading north: forward = map y
    assert torch.allclose(body[0].diagonal(), torch.tensor([1.0, 4.0, 0.1]), atol=1e-12)


def test_reduced_system_equals_explicit_jacobian_chain(float64, build):
    from pureacl.model.optimizer import ReducedSystem, robust_cost

    T_gt = torch.tensor([[1.0, -2.0, 0.3], [-0.5, 0.7, -2.2]])
    prob = build.known_problem(T_gt, sat_cams(2, 4, torch.float64), 12.0)
    prob.w_grd = torch.rand(prob.w_grd.shape, generator=torch.Generator().manual_seed(0))
    T = T_gt + torch.tensor([[0.37, -0.21, 0.05], [-3.0, 2.0, -0.2]])
    r, J, w = residuals(prob, T)
    _, drho = robust_cost((r**2).sum(-1), "cauchy", 0.25)
    g, H = normal_equations(r, J, w * drho)
    g2, H2, n = ReducedSystem(prob, "cauchy", 0.25)(T)
    assert torch.allclose(g, g2, rtol=1e-9, atol=1e-12) and torch.allclose(H, H2, rtol=1e-9, atol=1e-12)
    assert torch.equal(n, (w > 0).sum(-1))


def test_step_system_is_the_damped_reduced_system(float64, build):
    from pureacl.model.optimizer import ReducedSystem, lm_solve

    T_gt = torch.tensor([[1.0, -2.0, 0.3], [-0.5, 0.7, -2.2]])
    prob = build.known_problem(T_gt, sat_cams(2, 4, torch.float64), 12.0)
    T = T_gt + torch.tensor([[0.37, -0.21, 0.05], [-3.0, 2.0, -0.2]])
    lam = 0.03
    g, H, n = ReducedSystem(prob, "cauchy", 0.25)(T)
    minus_g, Hd, n2 = ReducedSystem(prob, "cauchy", 0.25, damping=lam).step_system(T)
    scale = (1.0 / prob.sat.camera.data[:, 2]) ** 2  # the eps I is added before the 1/mpp^2 scaling
    expected = H + lam * torch.diag_embed(H.diagonal(dim1=-2, dim2=-1)) + 1e-9 * scale[:, None, None] * torch.eye(3)
    assert torch.allclose(Hd, expected, rtol=1e-12, atol=1e-15) and torch.equal(minus_g, -g) and torch.equal(n, n2)
    d1, ok1 = lm_step(H, g, lam)
    d2, ok2 = lm_solve(Hd, minus_g)
    assert torch.allclose(d1, d2, rtol=1e-6) and torch.equal(ok1, ok2)


def test_failed_factorisation_without_gradients_takes_no_step(build):
    """Without autograd the loop skips the sanitising sync and masks failed samples instead."""
    T_gt = torch.zeros(2, 3)
    prob = build.known_problem(T_gt, sat_cams(2, 4, torch.float32), 20.0)
    prob.valid[1] = False
    prob.f_grd[1] = float("nan")  # a broken sample: its system is NaN and cannot be factorised
    T0 = T_gt + torch.tensor([1.0, 1.0, 0.05])
    with torch.inference_mode():
        T, its, _ = optimize_level(prob, T0, 5, 0.01, LMSettings())
    assert torch.isfinite(T).all() and torch.equal(T[1], T0[1]) and its[1] == 0
    assert (T[0] - T_gt[0]).abs().max() < (T0[0] - T_gt[0]).abs().max()
