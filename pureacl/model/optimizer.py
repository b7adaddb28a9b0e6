"""RPRB: Levenberg-Marquardt over the true 3-DoF pose (x, y, yaw) with a robust cost.

The residual of keypoint p at level l is ``r_p = F_sat(pi(T, p)) - f_p`` (D channels), with
``pi`` the orthographic projection of the ground point into the satellite level
(:func:`pureacl.geometry.J_project_ground_to_sat`). The Jacobian chain is
``J_r_T = J_F_p2D (interpolated feature gradient) @ J_p2D_T (projection x pose)``, and the
reduced 3x3 normal equations ``(H + lambda diag(H)) delta = -g`` are solved per sample with
``torch.linalg.cholesky_ex``; samples whose factorisation fails take no step. The pose is
updated additively in its parameters, ``T <- T + delta``, which is the parameterisation the
Jacobian is taken in. Point weights are ``w = V_sat O_sat(detached) V_grd O_grd``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..geometry import J_project_ground_to_sat, OrthoCamera, Pose2, body_to_plane, wrap_angle
from . import lm_fast
from .keypoints import sample_maps

DIAG_EPS = 1e-9
EPS_EYE = DIAG_EPS * torch.eye(3, dtype=torch.float64)


@dataclass
class SatLevel:
    """Satellite maps of one level: ``maps [B, C, h, w]`` stacks features (D), then, for
    ``grad_mode='central'``, their u and v gradients (2 D), then the weight ``V * O.detach()``."""

    maps: torch.Tensor
    camera: OrthoCamera
    dim: int
    grad_mode: str


@dataclass
class LevelProblem:
    """``p3D_body [B, P, 3]`` ground points, ``valid [B, P]``, ``f_grd [B, P, D]``, ``w_grd [B, P]``."""

    p3D_body: torch.Tensor
    valid: torch.Tensor
    f_grd: torch.Tensor
    w_grd: torch.Tensor
    sat: SatLevel


def central_gradients(feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Central differences of ``feat [B, D, h, w]`` along u and v (one-sided at the border)."""
    p = F.pad(feat, (1, 1, 1, 1), mode="replicate")
    du = (p[..., 1:-1, 2:] - p[..., 1:-1, :-2]) / 2
    dv = (p[..., 2:, 1:-1] - p[..., :-2, 1:-1]) / 2
    return du, dv


def make_sat_level(feat: torch.Tensor, V: torch.Tensor, O: torch.Tensor, camera: OrthoCamera,
                   grad_mode: str = "central", backend: str = "auto") -> SatLevel:
    """Stack the satellite maps once per level (``feat [B, D, h, w]``, ``V``/``O`` ``[B, h, w]``).

    Without gradient recording and with the kernels of :mod:`.lm_fast` (``backend``, as
    :attr:`LMSettings.backend`), the ``central`` maps are built in one pass in channels-last
    memory, the layout the kernels read (same values; a strided view for PyTorch code)."""
    mod = lm_fast.kernels_for_maps(feat, backend) if grad_mode == "central" else None
    if mod is not None:
        return SatLevel(lm_fast.sat_maps(mod, feat, V, O), camera, feat.shape[1], grad_mode)
    parts = [feat]
    if grad_mode == "central":
        parts += list(central_gradients(feat))
    elif grad_mode != "bilinear":
        raise ValueError(f"unknown grad_mode {grad_mode!r} (central, bilinear)")
    parts.append((V * O.detach()).unsqueeze(1))
    return SatLevel(torch.cat(parts, 1), camera, feat.shape[1], grad_mode)


def sample_bilinear_with_grad(maps: torch.Tensor, p2D: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear values and their exact derivative w.r.t. the pixel.

    Args:
        maps: ``[B, C, h, w]``; p2D: ``[B, P, 2]`` pixels (clamped to the map).
    Returns:
        values ``[B, P, C]`` and ``J_val_p2D [B, P, C, 2]``.
    """
    B, C, h, w = maps.shape
    u = p2D[..., 0].clamp(0, w - 1)
    v = p2D[..., 1].clamp(0, h - 1)
    u0 = u.floor().clamp(max=max(w - 2, 0))
    v0 = v.floor().clamp(max=max(h - 2, 0))
    a, b = (u - u0).unsqueeze(-1), (v - v0).unsqueeze(-1)
    u0, v0 = u0.long(), v0.long()
    flat = maps.flatten(2)

    def at(du: int, dv: int) -> torch.Tensor:
        idx = ((v0 + dv).clamp(max=h - 1) * w + (u0 + du).clamp(max=w - 1)).unsqueeze(1).expand(B, C, -1)
        return flat.gather(2, idx).transpose(1, 2)

    f00, f10, f01, f11 = at(0, 0), at(1, 0), at(0, 1), at(1, 1)
    val = (1 - a) * (1 - b) * f00 + a * (1 - b) * f10 + (1 - a) * b * f01 + a * b * f11
    d_u = (1 - b) * (f10 - f00) + b * (f11 - f01)
    d_v = (1 - a) * (f01 - f00) + a * (f11 - f10)
    return val, torch.stack([d_u, d_v], -1)


def robust_cost(s: torch.Tensor, kind: str, scale: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Robust cost ``rho(s)`` of squared residual norms ``s`` and its derivative ``rho'(s)``."""
    if kind == "l2":
        return s, torch.ones_like(s)
    c2 = scale**2
    if kind == "cauchy":
        return c2 * torch.log1p(s / c2), 1 / (1 + s / c2)
    if kind == "huber":
        inlier = s <= c2
        rs = s.clamp(min=1e-12).sqrt()
        return torch.where(inlier, s, 2 * scale * rs - c2), torch.where(inlier, torch.ones_like(s), scale / rs)
    raise ValueError(f"unknown robust cost {kind!r} (l2, cauchy, huber)")


def residuals(problem: LevelProblem, T: torch.Tensor, jacobians: bool = True
              ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """Residuals at the poses ``T [B, 3]`` (x, y, yaw).

    Returns:
        ``r [B, P, D]``, ``J_r_T [B, P, D, 3]`` (or None) and point weights ``w [B, P]``
        (zero for invalid points and points outside the satellite level: with ``central``
        gradients the maps fade to zero over the half pixel beyond the border, so the cost is
        continuous; ``bilinear`` cuts off at the border).
    """
    sat = problem.sat
    p2D, J_p2D_T = J_project_ground_to_sat(Pose2(T), problem.p3D_body, sat.camera)
    D = sat.dim
    if sat.grad_mode == "central":
        s = sample_maps(sat.maps, p2D, padding="zeros")
        F_sat, J_F_p2D = s[..., :D], torch.stack([s[..., D:2 * D], s[..., 2 * D:3 * D]], -1)
        inside = problem.valid
    else:
        s, J_s = sample_bilinear_with_grad(sat.maps, p2D)
        F_sat, J_F_p2D = s[..., :D], J_s[..., :D, :]
        inside = sat.camera.in_image(p2D) & problem.valid
    w = s[..., -1] * problem.w_grd * inside
    r = F_sat - problem.f_grd
    J = J_F_p2D @ J_p2D_T if jacobians else None
    return r, J, w


def normal_equations(r: torch.Tensor, J: torch.Tensor, W: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradient ``g [B, 3]`` and Gauss-Newton Hessian ``H [B, 3, 3]`` with point weights ``W [B, P]``."""
    JW = J * W[..., None, None]
    g = torch.einsum("bpd,bpdj->bj", r, JW)
    H = torch.einsum("bpdi,bpdj->bij", JW, J)
    return g, H


def damping_matrix(lam: torch.Tensor | float, dtype=None, device=None) -> torch.Tensor:
    """``[3, 3]`` factor ``1 + lam I``: ``H * damping_matrix(lam)`` is ``H + lam diag(H)``."""
    eye = torch.eye(3, dtype=dtype, device=device)
    return 1 + lam * eye


def lm_step(H: torch.Tensor, g: torch.Tensor, lam: torch.Tensor | float | None = None,
            damping: torch.Tensor | None = None, eps_eye: torch.Tensor | None = None,
            sanitize: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Damped step ``delta = -(H + lam diag(H))^-1 g`` -> ``delta [B, 3]``, ``ok [B]`` (factorised).

    ``damping`` (from :func:`damping_matrix`) and ``eps_eye`` (``EPS_EYE`` in H's dtype) may be
    passed instead of ``lam`` to save work in loops. ``sanitize``: see :func:`lm_solve`.
    """
    if damping is None:
        damping = damping_matrix(lam, H.dtype, H.device)
    Hd = torch.addcmul(EPS_EYE.to(H) if eps_eye is None else eps_eye, H, damping)
    return lm_solve(Hd, -g, sanitize)


def lm_solve(Hd: torch.Tensor, minus_g: torch.Tensor, sanitize: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """``delta = Hd^-1 (-g)`` for damped ``Hd [B, 3, 3]`` by ``cholesky_ex`` -> ``delta [B, 3]``, ``ok [B]``.

    With ``sanitize`` the samples whose factorisation failed get ``delta = 0`` (finite values and
    gradients); without it their ``delta`` is undefined (possibly NaN) and the caller must mask
    them with ``ok``, which saves a host synchronisation per call (the LM loop does this when no
    gradient is recorded).
    """
    L, info = torch.linalg.cholesky_ex(Hd)
    ok = info == 0
    if sanitize and not bool(ok.all()):
        eye = torch.eye(3, dtype=Hd.dtype, device=Hd.device)
        L, _ = torch.linalg.cholesky_ex(torch.where(ok[:, None, None], Hd, eye.expand_as(Hd)))
        minus_g = torch.where(ok[:, None], minus_g, torch.zeros_like(minus_g))
    return torch.cholesky_solve(minus_g.unsqueeze(-1), L).squeeze(-1), ok


def _reduction_matrix() -> torch.Tensor:
    """``[54, 12]`` map from the point sums ``Q[i, j]`` to the 9 entries of ``H / a^2`` and 3 of ``g / a``.

    ``i`` indexes the Gram matrix of (r, G_u, G_v) (0: r.r, 1: G_u.r, 2: G_v.r, 4: G_u.G_u,
    5: G_u.G_v, 8: G_v.G_v) and ``j`` the monomials (1, dE, dN, dE^2, dE dN, dN^2) of the
    point's map offset from the body origin.
    """
    M = torch.zeros(9, 6, 12, dtype=torch.float64)
    terms = {  # output index -> [(i, j, coefficient)]
        0: [(4, 0, 1)], 1: [(5, 0, -1)], 2: [(4, 2, -1), (5, 1, -1)],
        4: [(8, 0, 1)], 5: [(5, 2, 1), (8, 1, 1)], 8: [(4, 5, 1), (5, 4, 2), (8, 3, 1)],
        9: [(1, 0, 1)], 10: [(2, 0, -1)], 11: [(1, 2, -1), (2, 1, -1)],
    }
    for k, lst in terms.items():
        for i, j, c in lst:
            M[i, j, k] = c
    for a, b in ((3, 1), (6, 2), (7, 5)):  # symmetric entries of H
        M[..., a] = M[..., b]
    return M.reshape(54, 12)


REDUCTION = _reduction_matrix()


class ReducedSystem:
    """Fast path of :func:`residuals` + :func:`normal_equations` for ``grad_mode='central'``.

    The same analytic chain ``J_r_T = J_F_p2D @ J_p2D_T``, contracted before the sum over points:
    with ``G = J_F_p2D`` ([D, 2]) and ``J_p2D_T = a [[1, 0, -dN], [0, -1, -dE]]`` (``a = 1/mpp``,
    (dE, dN) the point's map offset from the body origin), every entry of
    ``H = sum_p W_p J_p2D_T^T G^T G J_p2D_T`` and ``g = sum_p W_p J_p2D_T^T G^T r`` is a linear
    combination of sums ``Q = sum_p W_p gram(r, G_u, G_v) (x) (1, dE, dN, dE^2, ...)``, one
    batched matmul. An iteration is one ``grid_sample`` and about 25 tensor operations.
    """

    def __init__(self, problem: LevelProblem, robust: str, robust_scale: float,
                 damping: torch.Tensor | float | None = None):
        sat = problem.sat
        if sat.grad_mode != "central":
            raise ValueError("ReducedSystem needs grad_mode='central'")
        if robust not in ("cauchy", "l2"):
            raise ValueError("ReducedSystem supports the cauchy and l2 costs")
        p = problem.p3D_body
        B, P, D = p.shape[0], p.shape[1], sat.dim
        self.p_plane = torch.stack([p[..., 0], -p[..., 1]], -1)  # planar body frame (forward, left)
        self.p_perp = torch.stack([p[..., 1], p[..., 0]], -1)  # the plane point turned by +90 deg
        f = problem.f_grd.transpose(1, 2)
        self.f = torch.cat([f, torch.zeros_like(f), torch.zeros_like(f)], 1)  # subtract from (F, G_u, G_v)
        self.c2 = robust_scale**2 if robust == "cauchy" else None
        # point weight times c^2: W = w rho'(s) = w c^2 / (c^2 + s) for Cauchy
        self.wg = problem.w_grd * problem.valid * (self.c2 or 1.0)
        cam = sat.camera.data
        size = cam[:, 0:2]
        gs = 2.0 / (size - 1).clamp(min=1)  # pixel -> grid_sample coordinates
        a = 1.0 / cam[:, 2:3]
        self.k = torch.stack([a[:, 0] * gs[:, 0], -a[:, 0] * gs[:, 1]], -1).unsqueeze(1)  # [B, 1, 2]
        self.off = (cam[:, 3:5] * gs - 1 - cam[:, 5:7] * self.k[:, 0]).unsqueeze(1)  # grid = (t + d) * k + off
        self.ones = torch.ones(B, P, 1, dtype=p.dtype, device=p.device)
        self.scale = torch.cat([(a * a).expand(B, 9), a.expand(B, 3)], -1)
        self.R = REDUCTION.to(p)
        if damping is not None:  # step_system: H + lam diag(H) + eps I and -g straight from the reduction
            lam = torch.as_tensor(damping, dtype=p.dtype, device=p.device).reshape(())
            one = torch.ones((), dtype=p.dtype, device=p.device)
            col = torch.stack([1 + lam, one, one, one, 1 + lam, one, one, one, 1 + lam, -one, -one, -one])
            self.R_step = self.R * col
            self.bias = torch.tensor([DIAG_EPS, 0, 0, 0, DIAG_EPS, 0, 0, 0, DIAG_EPS, 0, 0, 0],
                                     dtype=p.dtype, device=p.device)
        self.quarter = torch.tensor([0.0, torch.pi / 2], dtype=p.dtype, device=p.device)
        self.quad = (torch.tensor([0, 0, 1], device=p.device), torch.tensor([0, 1, 1], device=p.device))
        self.maps, self.D, self.B = sat.maps, D, B

    def _sums(self, T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``T [B, 3]`` -> point sums ``Q [B, 54]`` and the number of contributing points ``[B]``."""
        B, D = self.B, self.D
        cs = torch.cos(T[:, 2:] - self.quarter).unsqueeze(1)  # [B, 1, 2] (cos, sin)
        d = torch.addcmul(self.p_plane * cs[..., :1], self.p_perp, cs[..., 1:])  # [B, P, 2] (dE, dN)
        grid = torch.addcmul(torch.addcmul(self.off, T[:, None, :2], self.k), d, self.k)
        smp = F.grid_sample(self.maps, grid.unsqueeze(2), mode="bilinear", padding_mode="zeros",
                            align_corners=True)[..., 0]
        Y = (smp[:, :3 * D] - self.f).view(B, 3, D, -1)  # r, G_u, G_v
        gram = (Y.unsqueeze(1) * Y.unsqueeze(2)).sum(3).view(B, 9, -1)
        w = smp[:, 3 * D] * self.wg  # w (l2) or w c^2 (Cauchy), >= 0
        W = w if self.c2 is None else w / (gram[:, 0] + self.c2)  # times rho'(|r|^2)
        quad = d.index_select(-1, self.quad[0]) * d.index_select(-1, self.quad[1])  # dE^2, dE dN, dN^2
        mono = torch.cat([self.ones, d, quad], -1)  # [B, P, 6]
        return torch.bmm(gram * W.unsqueeze(1), mono).view(B, 54), torch.count_nonzero(w, -1)

    def __call__(self, T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``T [B, 3]`` -> gradient ``g [B, 3]``, Hessian ``H [B, 3, 3]``, contributing points ``[B]``."""
        Q, n = self._sums(T)
        out = Q @ self.R * self.scale
        return out[:, 9:], out[:, :9].view(self.B, 3, 3), n

    def step_system(self, T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``T [B, 3]`` -> ``-g [B, 3]``, damped ``H + lam diag(H) + eps I [B, 3, 3]`` (the ``damping`` given
        at construction) and the contributing points ``[B]``: the inputs of :func:`lm_solve`."""
        if not hasattr(self, "R_step"):
            raise ValueError("step_system needs the damping: build ReducedSystem(..., damping=lam)")
        Q, n = self._sums(T)
        out = torch.addmm(self.bias, Q, self.R_step) * self.scale
        return out[:, 9:], out[:, :9].view(self.B, 3, 3), n


@dataclass
class LMSettings:
    """Robust cost, damping and stopping rule of one LM run."""

    robust: str = "cauchy"
    robust_scale: float = 0.25
    min_points: int = 4
    early_stop: bool = False
    tol_translation: float = 1e-4  # metres
    tol_yaw: float = 1e-5  # radians
    # inference without gradients: auto | cpp | torch (the fused C++ kernels of lm_fast or this module)
    backend: str = "auto"


def optimize_level(problem: LevelProblem, T: torch.Tensor, iterations: int, lam: torch.Tensor | float,
                   st: LMSettings, hook: Callable[[int, torch.Tensor], None] | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Run up to ``iterations`` LM steps from ``T [B, 3]``.

    A sample takes no step where its factorisation fails or it has fewer than ``min_points``
    points; with ``st.early_stop`` a sample stops once its step is below tolerance (or fails),
    and the loop ends when all have stopped. Without gradient recording and without ``hook``
    the whole loop is one call of the fused kernel (:mod:`pureacl.model.lm_fast`, ``st.backend``).

    Returns:
        poses ``[B, 3]``, iterations taken ``[B]`` and converged ``[B]`` (a step below tolerance).
    """
    mod = lm_fast.kernels_for(problem, st) if hook is None else None
    if mod is not None:
        return lm_fast.optimize_level(mod, problem, T, iterations, lam, st)
    B = T.shape[0]
    active = torch.ones(B, dtype=torch.bool, device=T.device)
    converged = torch.zeros_like(active)
    steps = []
    sanitize = torch.is_grad_enabled()  # without gradients, failed samples are masked by torch.where
    fast = ReducedSystem(problem, st.robust, st.robust_scale, damping=lam) \
        if problem.sat.grad_mode == "central" and st.robust in ("cauchy", "l2") else None
    if fast is None:  # the explicit-Jacobian path damps H itself
        damping, eps_eye = damping_matrix(lam, T.dtype, T.device), EPS_EYE.to(T)
    for i in range(iterations):
        if fast is not None:
            minus_g, Hd, n = fast.step_system(T)
            delta, ok = lm_solve(Hd, minus_g, sanitize)
        else:
            r, J, w = residuals(problem, T)
            _, drho = robust_cost((r**2).sum(-1), st.robust, st.robust_scale)
            g, H = normal_equations(r, J, w * drho)
            n = (w > 0).sum(-1)
            delta, ok = lm_step(H, g, damping=damping, eps_eye=eps_eye, sanitize=sanitize)
        step = ok & (n >= st.min_points)
        if st.early_stop:
            step = step & active
        T = torch.where(step.unsqueeze(1), T + delta, T)
        steps.append(step)
        if hook is not None:
            hook(i, T)
        if st.early_stop or i == iterations - 1:
            small = (delta[:, :2].norm(dim=-1) < st.tol_translation) & (delta[:, 2].abs() < st.tol_yaw)
            converged = converged | (small & step)
            if st.early_stop:
                active = step & ~small
                if not bool(active.any()):
                    break
    its = torch.stack(steps).sum(0) if steps else torch.zeros(B, dtype=torch.long, device=T.device)
    return T, its, converged


def evaluate_cost(problem: LevelProblem, T: torch.Tensor, st: LMSettings) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean weighted robust cost ``[B]`` at ``T [B, 3]`` and the number of contributing points ``[B]``."""
    r, _, w = residuals(problem, T, jacobians=False)
    rho, _ = robust_cost((r**2).sum(-1), st.robust, st.robust_scale)
    n = (w > 0).sum(-1)
    return (w * rho).sum(-1) / n.clamp(min=1), n


def covariance(problem: LevelProblem, T: torch.Tensor, st: LMSettings
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``Sigma_map = s H^-1`` at ``T [B, 3]`` with ``s`` the weighted residual variance.

    Returns:
        ``cov_map [B, 3, 3]`` (x, y, yaw in the map frame), cost ``[B]``, number of points ``[B]``.
    """
    mod = lm_fast.kernels_for(problem, st)
    if mod is not None:
        H, _, Ws2, wrho, n = lm_fast.system(mod, problem, T, st)
    else:
        r, J, w = residuals(problem, T)
        s2 = (r**2).sum(-1)
        rho, drho = robust_cost(s2, st.robust, st.robust_scale)
        W = w * drho
        _, H = normal_equations(r, J, W)
        n = (w > 0).sum(-1)
        Ws2, wrho = (W * s2).sum(-1), (w * rho).sum(-1)
    dof = (n * problem.sat.dim - 3).clamp(min=1)
    scale = Ws2 / dof
    eye = torch.eye(3, dtype=H.dtype, device=H.device)
    L, info = torch.linalg.cholesky_ex(H + DIAG_EPS * eye)
    bad = (info != 0) | (n < st.min_points)
    L = torch.where(bad[:, None, None], eye.expand_as(H), L)
    cov = torch.cholesky_inverse(L) * scale[:, None, None]
    cov = torch.where(bad[:, None, None], torch.diag_embed(torch.full_like(cov[..., 0], float("inf"))), cov)
    cost = wrho / n.clamp(min=1)
    return cov, cost, n


def cov_map_to_body(cov_map: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Rotate the xy block into the planar body frame (forward, left): ``A Sigma A^T``, ``A = diag(R^T, 1)``."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    A = torch.stack([torch.stack([c, s, z], -1), torch.stack([-s, c, z], -1), torch.stack([z, z, o], -1)], -2)
    finite = torch.isfinite(cov_map).all(-1).all(-1)
    safe = torch.where(finite[:, None, None], cov_map, torch.zeros_like(cov_map))
    out = A @ safe @ A.transpose(-1, -2)
    return torch.where(finite[:, None, None], out, cov_map)


def wrap_pose(T: torch.Tensor) -> torch.Tensor:
    """``[B, 3]`` with the yaw wrapped to [-pi, pi)."""
    return torch.cat([T[:, :2], wrap_angle(T[:, 2:])], -1)


@dataclass
class BasinResult:
    """Dense search of one level's cost over a pose window around a prior.

    ``T_best [B, 3]`` the grid pose of least cost; ``cost_best [B]``; ``margin [B]`` the relative
    gap ``(c_2 - c_best) / c_best`` to the best pose outside the best basin (farther than the
    separation in position or yaw); ``cov [B, 3, 3]`` the second moments of the grid poses about
    ``T_best`` under ``exp(-(c - c_best) / (temperature c_best))`` (map axes); ``costs [B, G]``
    and ``poses [B, G, 3]`` the whole landscape.
    """

    T_best: torch.Tensor
    cost_best: torch.Tensor
    margin: torch.Tensor
    cov: torch.Tensor
    costs: torch.Tensor
    poses: torch.Tensor


def _grid_half(half: float, step: float) -> int:
    return max(int(round(half / step)), 0) if step > 0 else 0


def pose_grid_shape(xy_m: float, xy_step_m: float, yaw_rad: float, yaw_step_rad: float) -> tuple[int, int, int]:
    """``(nx, ny, nyaw)`` of :func:`pose_grid`: pose ``(i, j, k)`` is at index ``(i ny + j) nyaw + k``."""
    n_xy, n_yaw = 2 * _grid_half(xy_m, xy_step_m) + 1, 2 * _grid_half(yaw_rad, yaw_step_rad) + 1
    return n_xy, n_xy, n_yaw


def pose_grid(T_init: torch.Tensor, xy_m: float, xy_step_m: float, yaw_rad: float, yaw_step_rad: float
              ) -> torch.Tensor:
    """``[B, G, 3]`` poses ``T_init + (dx, dy, dyaw)`` on a regular grid over ``+-xy_m`` (map axes)
    and ``+-yaw_rad``, the prior itself included (the product grid of :func:`pose_grid_shape`)."""
    def axis(half: float, step: float) -> torch.Tensor:
        n = _grid_half(half, step)
        return torch.arange(-n, n + 1, dtype=T_init.dtype, device=T_init.device) * (step if n else 0.0)

    dx, dyaw = axis(xy_m, xy_step_m), axis(yaw_rad, yaw_step_rad)
    gx, gy, gt = torch.meshgrid(dx, dx, dyaw, indexing="ij")
    offsets = torch.stack([gx.reshape(-1), gy.reshape(-1), gt.reshape(-1)], -1)
    return T_init[:, None, :] + offsets[None]


def grid_costs(problem: LevelProblem, poses: torch.Tensor, st: LMSettings,
               shape: tuple[int, int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean weighted robust cost ``[B, G]`` (as :func:`evaluate_cost`) and point counts ``[B, G]``
    at ``poses [B, G, 3]``, in one batched lookup (one kernel call without gradients, :mod:`.lm_fast`).
    ``shape``: ``(nx, ny, nyaw)`` where the poses are :func:`pose_grid`'s product grid
    (:func:`pose_grid_shape`), which the kernel evaluates faster; the values are the same."""
    mod = lm_fast.kernels_for(problem, st, lm=False)
    if mod is not None:
        return lm_fast.grid_costs(mod, problem, poses, st, shape)
    B, G, _ = poses.shape
    P = problem.p3D_body.shape[1]
    sat, D = problem.sat, problem.sat.dim
    p_plane = body_to_plane(problem.p3D_body)[:, None]                  # [B, 1, P, 2]
    c, s = torch.cos(poses[..., 2:3]), torch.sin(poses[..., 2:3])       # [B, G, 1]
    x = c * p_plane[..., 0] - s * p_plane[..., 1] + poses[..., 0:1]
    y = s * p_plane[..., 0] + c * p_plane[..., 1] + poses[..., 1:2]
    p2D = sat.camera.world2image(torch.stack([x, y], -1).reshape(B, G * P, 2))
    maps = torch.cat([sat.maps[:, :D], sat.maps[:, -1:]], 1)
    vals = sample_maps(maps, p2D, padding="zeros").view(B, G, P, D + 1)
    if sat.grad_mode != "central":
        inside = sat.camera.in_image(p2D).view(B, G, P)
    else:
        inside = torch.ones(B, G, P, dtype=torch.bool, device=poses.device)
    w = vals[..., -1] * problem.w_grd[:, None] * (inside & problem.valid[:, None])
    rho, _ = robust_cost(((vals[..., :D] - problem.f_grd[:, None]) ** 2).sum(-1), st.robust, st.robust_scale)
    n = (w > 0).sum(-1)
    return (w * rho).sum(-1) / n.clamp(min=1), n


def strongest_points(problem: LevelProblem, k: int) -> LevelProblem:
    """The problem restricted to its ``k`` valid points of largest ground weight (all when fewer)."""
    P = problem.p3D_body.shape[1]
    if P <= k:
        return problem
    score = torch.where(problem.valid, problem.w_grd, torch.full_like(problem.w_grd, -1.0))
    idx = score.topk(k, dim=1).indices
    take = lambda x: x.gather(1, idx.view(*idx.shape, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:]))  # noqa: E731
    return LevelProblem(take(problem.p3D_body), take(problem.valid), take(problem.f_grd), take(problem.w_grd),
                        problem.sat)


def basin_search(problem: LevelProblem, T_init: torch.Tensor, st: LMSettings, xy_m: float = 6.0,
                 xy_step_m: float = 1.5, yaw_rad: float = 0.26, yaw_step_rad: float = 0.052,
                 sep_m: float = 2.0, sep_rad: float = 0.09, temperature: float = 0.05,
                 max_points: int = 128) -> BasinResult:
    """Dense cost over the prior's window (:func:`pose_grid`), its best pose and its landscape,
    on the ``max_points`` strongest points (:func:`strongest_points`)."""
    problem = strongest_points(problem, max_points)
    poses = pose_grid(T_init, xy_m, xy_step_m, yaw_rad, yaw_step_rad)
    costs, n = grid_costs(problem, poses, st, pose_grid_shape(xy_m, xy_step_m, yaw_rad, yaw_step_rad))
    costs = torch.where(n >= st.min_points, costs, torch.full_like(costs, float("inf")))
    c_best, i_best = costs.min(-1)
    T_best = poses.gather(1, i_best[:, None, None].expand(-1, 1, 3))[:, 0]
    d = poses - T_best[:, None]
    d = torch.cat([d[..., :2], wrap_angle(d[..., 2:])], -1)
    far = (d[..., :2].norm(dim=-1) > sep_m) | (d[..., 2].abs() > sep_rad)
    c_far = torch.where(far, costs, torch.full_like(costs, float("inf"))).min(-1)[0]
    scale = c_best.clamp(min=1e-9)
    margin = (c_far - c_best) / scale
    logits = -(costs - c_best[:, None]) / (temperature * scale[:, None])
    p = torch.softmax(torch.where(torch.isfinite(logits), logits, torch.full_like(logits, -1e30)), -1)
    cov = torch.einsum("bg,bgi,bgj->bij", p, d, d)
    return BasinResult(T_best, c_best, margin, cov, costs, poses)
