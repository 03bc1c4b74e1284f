"""Rigid motion of an obstacle: a constant velocity and angular velocity from t = 0 until a
stop time, then at rest.

At time t (te = t clipped to [0, stop_time]) the body is rotated by the angle |omega| te
about the axis omega through its pivot, and the pivot has moved by velocity * te: a body
point p (as placed in the scene) is at R(t) (p - pivot) + pivot + velocity * te, and moves
at velocity + omega x (x - c(t)) (c(t) the pivot's position) while the motion lasts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def rotation_matrix(rotation_vector) -> np.ndarray:
    """Rodrigues' formula: the rotation by |r| about the axis r."""
    r = np.asarray(rotation_vector, dtype=np.float64)
    angle = float(np.linalg.norm(r))
    if angle == 0.0:
        return np.eye(3)
    k = r / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * (kx @ kx)


@dataclass(frozen=True)
class RigidMotion:
    velocity: tuple = (0.0, 0.0, 0.0)
    angular_velocity: tuple = (0.0, 0.0, 0.0)
    pivot: tuple = (0.0, 0.0, 0.0)
    stop_time: float | None = None

    def elapsed(self, t: float) -> float:
        return max(0.0, t if self.stop_time is None else min(t, self.stop_time))

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R, c): the rotation and the pivot's position at time t."""
        te = self.elapsed(t)
        c = np.asarray(self.pivot, dtype=np.float64) + te * np.asarray(self.velocity, dtype=np.float64)
        return rotation_matrix(te * np.asarray(self.angular_velocity, dtype=np.float64)), c

    def place(self, points, t: float) -> np.ndarray:
        """Where the body points ``points`` (N, 3, as placed in the scene) are at time t."""
        rot, c = self.pose(t)
        return (np.asarray(points, dtype=np.float64) - np.asarray(self.pivot)) @ rot.T + c

    def to_body(self, points, t: float) -> np.ndarray:
        """The inverse of :meth:`place`: world points at time t in the scene's placement."""
        rot, c = self.pose(t)
        return (np.asarray(points, dtype=np.float64) - c) @ rot + np.asarray(self.pivot)

    def velocities_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(velocity, angular velocity) at time t (zero once stopped)."""
        if self.stop_time is not None and t >= self.stop_time:
            return np.zeros(3), np.zeros(3)
        return np.asarray(self.velocity, dtype=np.float64), np.asarray(self.angular_velocity, dtype=np.float64)

    def max_speed(self, t: float, reach: float) -> float:
        """Fastest point of a body within ``reach`` of the pivot at time t."""
        v, w = self.velocities_at(t)
        return float(np.linalg.norm(v) + np.linalg.norm(w) * reach)
