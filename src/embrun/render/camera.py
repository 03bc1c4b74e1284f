"""A fixed perspective camera framing the domain in a 3/4 view (y or z up)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NEAR = 1e-4


@dataclass
class Camera:
    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov_y: float  # vertical field of view, radians
    width: int
    height: int

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f = self.target - self.eye
        f = f / np.linalg.norm(f)
        r = np.cross(f, self.up)
        r = r / np.linalg.norm(r)
        return r, np.cross(r, f), f

    @property
    def focal_px(self) -> float:
        return 0.5 * self.height / np.tan(0.5 * self.fov_y)

    def to_view(self, p: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> view coordinates (right, up, depth along the view)."""
        r, u, f = self.basis()
        return (np.asarray(p, dtype=np.float64) - self.eye) @ np.stack([r, u, f], axis=1)

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World points -> (x pixel, y pixel, depth); y pixels grow downwards."""
        v = self.to_view(p)
        z = np.maximum(v[:, 2], NEAR)
        fp = self.focal_px
        return 0.5 * self.width + fp * v[:, 0] / z, 0.5 * self.height - fp * v[:, 1] / z, v[:, 2]


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    idx = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    return np.where(idx == 0, lo, hi).astype(np.float64)


def camera_for_bounds(lo, hi, width: int, height: int, up_axis: str = "y",
                      fov_deg: float = 35.0, fill: float = 0.9) -> Camera:
    """A 3/4 view from front-right and above that fits the box [lo, hi] in the image."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    center = 0.5 * (lo + hi)
    if up_axis == "z":
        up, direction = np.array([0.0, 0.0, 1.0]), np.array([0.9, -1.4, 0.75])
    else:
        up, direction = np.array([0.0, 1.0, 0.0]), np.array([0.9, 0.75, 1.4])
    direction /= np.linalg.norm(direction)
    dist = 2.0 * max(np.linalg.norm(hi - lo), 1e-6)
    corners = box_corners(lo, hi)
    cam = Camera(center + dist * direction, center, up, np.radians(fov_deg), width, height)
    for _ in range(10):  # centre the projected box, then pull in / push out until it fills
        x, y, z = cam.project(corners)
        r, u, _f = cam.basis()
        scale = np.linalg.norm(cam.target - cam.eye) / cam.focal_px
        shift = scale * (r * (0.5 * (x.max() + x.min() - width))
                         - u * (0.5 * (y.max() + y.min() - height)))
        ext = max((x.max() - x.min()) / width, (y.max() - y.min()) / height)
        dist *= 0.5 + 0.5 * ext / fill
        target = cam.target + shift
        cam = Camera(target + dist * direction, target, up, cam.fov_y, width, height)
    return cam
