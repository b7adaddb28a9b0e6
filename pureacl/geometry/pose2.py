"""Batched SE(2) poses backed by one tensor ``[..., 3]`` = (x, y, yaw)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from .conventions import wrap_angle


class Pose2:
    """A batch of 2-D rigid transforms ``T_a2b`` with parameters (x, y, yaw).

    ``T_a2b.transform(p_a)`` returns ``p_b = R(yaw) @ p_a + t``. Poses compose with ``@``:
    ``T_b2c @ T_a2b == T_a2c``. Every operation broadcasts over the leading dimensions.
    """

    __slots__ = ("data",)

    def __init__(self, data: torch.Tensor):
        if data.shape[-1] != 3:
            raise ValueError(f"Pose2 expects [..., 3] (x, y, yaw), got shape {tuple(data.shape)}")
        self.data = data

    # construction -------------------------------------------------------------------------
    @classmethod
    def from_xyyaw(cls, x, y, yaw) -> Pose2:
        """Build from broadcastable x, y (metres) and yaw (radians)."""
        x, y, yaw = torch.broadcast_tensors(*[torch.as_tensor(v, dtype=torch.float64) for v in (x, y, yaw)])
        return cls(torch.stack([x, y, yaw], -1))

    @classmethod
    def identity(cls, shape: Sequence[int] = (), dtype=torch.float32, device=None) -> Pose2:
        return cls(torch.zeros(*shape, 3, dtype=dtype, device=device))

    @classmethod
    def stack(cls, poses: Sequence[Pose2], dim: int = 0) -> Pose2:
        return cls(torch.stack([p.data for p in poses], dim=dim if dim >= 0 else dim - 1))

    # accessors ----------------------------------------------------------------------------
    @property
    def t(self) -> torch.Tensor:
        """[..., 2] translation."""
        return self.data[..., :2]

    @property
    def yaw(self) -> torch.Tensor:
        """[...] heading in radians."""
        return self.data[..., 2]

    @property
    def R(self) -> torch.Tensor:
        """[..., 2, 2] rotation matrix."""
        c, s = torch.cos(self.yaw), torch.sin(self.yaw)
        return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)

    @property
    def shape(self) -> torch.Size:
        return self.data.shape[:-1]

    @property
    def dtype(self) -> torch.dtype:
        return self.data.dtype

    def __getitem__(self, idx) -> Pose2:
        return Pose2(self.data[idx])

    def __len__(self) -> int:
        return self.data.shape[0]

    def to(self, *args, **kwargs) -> Pose2:
        return Pose2(self.data.to(*args, **kwargs))

    def detach(self) -> Pose2:
        return Pose2(self.data.detach())

    def numpy(self):
        return self.data.detach().cpu().numpy()

    def __repr__(self) -> str:
        return f"Pose2({self.data.tolist()})"

    # group operations ---------------------------------------------------------------------
    def inv(self) -> Pose2:
        """Inverse transform ``T_b2a``."""
        R_inv = self.R.transpose(-1, -2)
        t_inv = -(R_inv @ self.t.unsqueeze(-1)).squeeze(-1)
        return Pose2(torch.cat([t_inv, -self.yaw.unsqueeze(-1)], -1))

    def __matmul__(self, other: Pose2) -> Pose2:
        """Composition ``self ∘ other``: apply ``other`` first."""
        t = (self.R @ other.t.unsqueeze(-1)).squeeze(-1) + self.t
        yaw = wrap_angle(self.yaw + other.yaw)
        return Pose2(torch.cat([t, yaw.unsqueeze(-1)], -1))

    def between(self, other: Pose2) -> Pose2:
        """Relative pose ``self⁻¹ ∘ other`` (the GTSAM ``between`` convention)."""
        return self.inv() @ other

    def transform(self, p: torch.Tensor) -> torch.Tensor:
        """Apply to points.

        Args:
            p: [..., N, 2] points in the source frame (leading dims broadcast with the pose).
        Returns:
            [..., N, 2] points in the target frame.
        """
        return p @ self.R.transpose(-1, -2) + self.t.unsqueeze(-2)

    def J_transform(self, p: torch.Tensor) -> torch.Tensor:
        """Jacobian of :meth:`transform` w.r.t. the parameters (x, y, yaw).

        Args:
            p: [..., N, 2] source points.
        Returns:
            [..., N, 2, 3] ``J_p_pose``.
        """
        c = torch.cos(self.yaw)[..., None]
        s = torch.sin(self.yaw)[..., None]
        px, py = p[..., 0], p[..., 1]
        one = torch.ones_like(px * c)
        zero = torch.zeros_like(one)
        row_x = torch.stack([one, zero, -s * px - c * py], -1)
        row_y = torch.stack([zero, one, c * px - s * py], -1)
        return torch.stack([row_x, row_y], -2)

    def magnitude(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Translation norm (m) and absolute wrapped yaw (rad)."""
        return self.t.norm(dim=-1), wrap_angle(self.yaw).abs()
