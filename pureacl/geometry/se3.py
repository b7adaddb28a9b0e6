"""Rigid SE(3) transforms for camera extrinsics (``T_cam2body``)."""

from __future__ import annotations

import math

import torch


class Pose3:
    """A batch of rigid transforms ``T_a2b`` with rotation ``R [..., 3, 3]`` and ``t [..., 3]``."""

    __slots__ = ("R", "t")

    def __init__(self, R: torch.Tensor, t: torch.Tensor):
        if R.shape[-2:] != (3, 3) or t.shape[-1] != 3:
            raise ValueError(f"Pose3 expects R [...,3,3] and t [...,3], got {tuple(R.shape)}, {tuple(t.shape)}")
        self.R, self.t = R, t

    @classmethod
    def identity(cls, dtype=torch.float32) -> Pose3:
        return cls(torch.eye(3, dtype=dtype), torch.zeros(3, dtype=dtype))

    @classmethod
    def from_matrix(cls, T) -> Pose3:
        """From a [..., 4, 4] or [..., 3, 4] homogeneous matrix (tensor or array)."""
        T = torch.as_tensor(T)
        return cls(T[..., :3, :3], T[..., :3, 3])

    def matrix(self) -> torch.Tensor:
        """[..., 4, 4] homogeneous matrix."""
        T = torch.zeros(*self.R.shape[:-2], 4, 4, dtype=self.R.dtype, device=self.R.device)
        T[..., :3, :3] = self.R
        T[..., :3, 3] = self.t
        T[..., 3, 3] = 1
        return T

    def inv(self) -> Pose3:
        R_inv = self.R.transpose(-1, -2)
        return Pose3(R_inv, -(R_inv @ self.t.unsqueeze(-1)).squeeze(-1))

    def __matmul__(self, other: Pose3) -> Pose3:
        return Pose3(self.R @ other.R, (self.R @ other.t.unsqueeze(-1)).squeeze(-1) + self.t)

    def transform(self, p: torch.Tensor) -> torch.Tensor:
        """[..., N, 3] points in frame a -> [..., N, 3] in frame b."""
        return p @ self.R.transpose(-1, -2) + self.t.unsqueeze(-2)

    def to(self, *args, **kwargs) -> Pose3:
        return Pose3(self.R.to(*args, **kwargs), self.t.to(*args, **kwargs))

    def __repr__(self) -> str:
        return f"Pose3(R={self.R.tolist()}, t={self.t.tolist()})"


# Camera axes (x right, y down, z forward) expressed in the FRD body frame for a camera
# looking along the body's forward axis: cam x -> body y (right), cam y -> body z (down),
# cam z -> body x (forward).
R_CAM_FORWARD2BODY = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64)


def camera_extrinsics(yaw_deg: float, height: float, x: float = 0.0, y: float = 0.0,
                      pitch_deg: float = 0.0, dtype=None) -> Pose3:
    """``T_cam2body`` of a camera mounted ``height`` m above the ground at body (x, y).

    Args:
        yaw_deg: mounting yaw in the body frame, clockwise seen from above (towards body
            +y, i.e. right): 0 = front, 90 = right, 180 = rear, -90 = left.
        height: camera height above the ground in metres (body z = -height).
        pitch_deg: optical axis pitch, positive looking down.
    """
    a, p = math.radians(yaw_deg), math.radians(pitch_deg)
    # rotation about body z (down axis): positive angle turns forward towards right
    Rz = torch.tensor([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]],
                      dtype=torch.float64)
    # pitch about camera x axis: positive tilts the optical axis down (towards cam +y)
    Rx = torch.tensor([[1, 0, 0], [0, math.cos(p), math.sin(p)], [0, -math.sin(p), math.cos(p)]],
                      dtype=torch.float64)
    R = Rz @ R_CAM_FORWARD2BODY @ Rx
    t = torch.tensor([x, y, -height], dtype=torch.float64)
    dtype = dtype or torch.get_default_dtype()
    return Pose3(R.to(dtype), t.to(dtype))
