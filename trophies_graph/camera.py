"""Pinhole cameras with OpenCV distortion: projection with Jacobians, undistortion, extrinsics.

Frames: a camera's pose is ``w_T_c`` (camera → world, OpenCV camera axes x right, y down, z
forward). Pixel origin at the top-left corner of the top-left pixel's centre, as OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trophies_graph.errors import InputError, check_array


@dataclass(frozen=True)
class Intrinsics:
    """Focal lengths and principal point (px), image size (px), OpenCV distortion (k1,k2,p1,p2,k3)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self):
        vals = np.array([self.fx, self.fy, self.cx, self.cy], dtype=float)
        if not np.isfinite(vals).all() or self.fx <= 0 or self.fy <= 0:
            raise InputError(f"intrinsics: focal lengths must be positive and finite, got fx={self.fx}, fy={self.fy}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise InputError(f"intrinsics: image size must be positive, got {self.width}×{self.height}")
        d = check_array(self.dist, "intrinsics dist (k1, k2, p1, p2, k3)", (None,))
        if len(d) > 5:
            raise InputError(f"intrinsics dist: at most 5 coefficients (k1,k2,p1,p2,k3), got {len(d)}")
        object.__setattr__(self, "dist", tuple(float(v) for v in np.pad(d, (0, 5 - len(d)))))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_K(cls, K, width: int, height: int, dist=(0.0,) * 5) -> "Intrinsics":
        K = check_array(K, "camera matrix K", (3, 3))
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height, tuple(np.ravel(dist)))

    def as_array(self) -> np.ndarray:
        """(9,) [fx, fy, cx, cy, k1, k2, p1, p2, k3], the layout numba kernels take."""
        return np.array([self.fx, self.fy, self.cx, self.cy, *self.dist])
