"""Pinhole ground cameras and the north-up orthographic satellite camera."""

from __future__ import annotations

import torch

EPS_DEPTH = 1e-6


class Camera:
    """A batch of pinhole cameras, ``data [..., 6]`` = (w, h, fx, fy, cx, cy) in pixels."""

    __slots__ = ("data",)

    def __init__(self, data: torch.Tensor):
        if data.shape[-1] != 6:
            raise ValueError(f"Camera expects [..., 6] (w, h, fx, fy, cx, cy), got {tuple(data.shape)}")
        self.data = data

    @classmethod
    def from_K(cls, K, width: int, height: int, dtype=None) -> Camera:
        """From a 3x3 (or 3x4 projection) matrix and the image size."""
        K = torch.as_tensor(K, dtype=torch.float64)
        vals = [width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
        return cls(torch.tensor(vals, dtype=dtype or torch.get_default_dtype()))

    @property
    def size(self) -> torch.Tensor:
        """[..., 2] (w, h)."""
        return self.data[..., :2]

    @property
    def f(self) -> torch.Tensor:
        return self.data[..., 2:4]

    @property
    def c(self) -> torch.Tensor:
        return self.data[..., 4:6]

    def K(self) -> torch.Tensor:
        """[..., 3, 3] intrinsic matrix."""
        fx, fy, cx, cy = self.data[..., 2], self.data[..., 3], self.data[..., 4], self.data[..., 5]
        z, o = torch.zeros_like(fx), torch.ones_like(fx)
        return torch.stack([torch.stack([fx, z, cx], -1), torch.stack([z, fy, cy], -1),
                            torch.stack([z, z, o], -1)], -2)

    def scale(self, s: float | tuple[float, float]) -> Camera:
        """Camera of the image resized by ``s`` (sx, sy): c -> (c + 0.5) * s - 0.5."""
        s = torch.as_tensor(s, dtype=self.data.dtype).expand(2)
        return Camera(torch.cat([self.size * s, self.f * s, (self.c + 0.5) * s - 0.5], -1))

    def resize(self, width: int, height: int) -> Camera:
        """Camera of the image resized to exactly (width, height)."""
        new_size = torch.tensor([width, height], dtype=self.data.dtype).expand_as(self.size)
        s = new_size / self.size
        return Camera(torch.cat([new_size, self.f * s, (self.c + 0.5) * s - 0.5], -1))

    def crop(self, x0: float, y0: float, width: int, height: int) -> Camera:
        """Camera of the crop whose top-left pixel is (x0, y0)."""
        off = torch.tensor([x0, y0], dtype=self.data.dtype)
        size = torch.tensor([width, height], dtype=self.data.dtype).expand_as(self.size)
        return Camera(torch.cat([size, self.f, self.c - off], -1))

    def project(self, p3D_cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Project camera-frame points.

        Args:
            p3D_cam: [..., N, 3].
        Returns:
            p2D [..., N, 2] pixels and valid [..., N] (in front of the camera and inside).
        """
        z = p3D_cam[..., 2]
        valid = z > EPS_DEPTH
        p2D = p3D_cam[..., :2] / z.clamp(min=EPS_DEPTH).unsqueeze(-1)
        p2D = p2D * self.f.unsqueeze(-2) + self.c.unsqueeze(-2)
        return p2D, valid & self.in_image(p2D)

    def in_image(self, p2D: torch.Tensor) -> torch.Tensor:
        """[..., N] whether pixels lie inside the image (pixel centres span [-0.5, size-0.5])."""
        size = self.size.unsqueeze(-2)
        return ((p2D >= -0.5) & (p2D <= size - 0.5)).all(-1)

    def rays(self, p2D: torch.Tensor) -> torch.Tensor:
        """[..., N, 2] pixels -> [..., N, 3] camera-frame rays with z = 1."""
        xy = (p2D - self.c.unsqueeze(-2)) / self.f.unsqueeze(-2)
        return torch.cat([xy, torch.ones_like(xy[..., :1])], -1)

    def to(self, *args, **kwargs) -> Camera:
        return Camera(self.data.to(*args, **kwargs))

    def __getitem__(self, idx) -> Camera:
        return Camera(self.data[idx])

    def __repr__(self) -> str:
        return f"Camera({self.data.tolist()})"


class OrthoCamera:
    """North-up orthographic satellite camera, ``data [..., 7]`` = (w, h, mpp, cu, cv, e0, n0).

    Pixel (cu, cv) images the map point (e0, n0); u grows east and v grows south:
    ``u = cu + (E - e0) / mpp``, ``v = cv - (N - n0) / mpp``.
    """

    __slots__ = ("data",)

    def __init__(self, data: torch.Tensor):
        if data.shape[-1] != 7:
            raise ValueError(f"OrthoCamera expects [..., 7] (w, h, mpp, cu, cv, e0, n0), got {tuple(data.shape)}")
        self.data = data

    @classmethod
    def centred(cls, width: int, height: int, mpp: float, e0: float, n0: float,
                dtype=None) -> OrthoCamera:
        """Image of size (width, height) whose centre ((w-1)/2, (h-1)/2) images (e0, n0)."""
        return cls(torch.tensor([width, height, mpp, (width - 1) / 2, (height - 1) / 2, e0, n0],
                                dtype=torch.float64).to(dtype or torch.get_default_dtype()))

    @property
    def size(self) -> torch.Tensor:
        return self.data[..., :2]

    @property
    def mpp(self) -> torch.Tensor:
        return self.data[..., 2]

    @property
    def c(self) -> torch.Tensor:
        return self.data[..., 3:5]

    @property
    def origin(self) -> torch.Tensor:
        """[..., 2] map point (e0, n0) imaged at ``c``."""
        return self.data[..., 5:7]

    def world2image(self, p2D_map: torch.Tensor) -> torch.Tensor:
        """[..., N, 2] map (E, N) -> [..., N, 2] satellite pixels."""
        d = (p2D_map - self.origin.unsqueeze(-2)) / self.mpp[..., None, None]
        return self.c.unsqueeze(-2) + torch.stack([d[..., 0], -d[..., 1]], -1)

    def image2world(self, p2D_sat: torch.Tensor) -> torch.Tensor:
        """[..., N, 2] satellite pixels -> [..., N, 2] map (E, N)."""
        d = (p2D_sat - self.c.unsqueeze(-2)) * self.mpp[..., None, None]
        return self.origin.unsqueeze(-2) + torch.stack([d[..., 0], -d[..., 1]], -1)

    def J_world2image(self) -> torch.Tensor:
        """[..., 2, 2] constant Jacobian of :meth:`world2image` w.r.t. the map point."""
        inv = 1.0 / self.mpp
        z = torch.zeros_like(inv)
        return torch.stack([torch.stack([inv, z], -1), torch.stack([z, -inv], -1)], -2)

    def in_image(self, p2D: torch.Tensor) -> torch.Tensor:
        size = self.size.unsqueeze(-2)
        return ((p2D >= -0.5) & (p2D <= size - 0.5)).all(-1)

    def scale(self, s: float) -> OrthoCamera:
        """Camera of the image resized by s (same ground footprint, mpp / s)."""
        d = self.data
        c = (self.c + 0.5) * s - 0.5
        return OrthoCamera(torch.cat([d[..., :2] * s, (d[..., 2] / s).unsqueeze(-1), c, d[..., 5:7]], -1))

    def to(self, *args, **kwargs) -> OrthoCamera:
        return OrthoCamera(self.data.to(*args, **kwargs))

    def __getitem__(self, idx) -> OrthoCamera:
        return OrthoCamera(self.data[idx])

    def __repr__(self) -> str:
        return f"OrthoCamera({self.data.tolist()})"
