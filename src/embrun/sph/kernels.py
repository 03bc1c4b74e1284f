"""SPH smoothing kernels in 3D, written by their support radius H (W = 0 for r >= H).

Each kernel has a value ``W(r, H)`` and a gradient ``grad W(x_ij, H)`` (with respect to
x_i, x_ij = x_i - x_j) as ``@wp.func``, selected at run time by an integer id from
:data:`KERNEL_IDS`, plus a NumPy twin (:func:`w_numpy`, :func:`grad_numpy`) for tests
and set-up. All are normalised: the integral of W over R^3 is 1.

- cubic spline (Monaghan 1992; Koschier et al. 2019 tutorial Eq. 1.11 with support H = 2h)
- poly6 and spiky (Mueller et al. 2003)
- Wendland C2 (Wendland 1995; Dehnen & Aly 2012 normalisation)

and the two kernels of the surface tension and adhesion (Akinci, Akinci & Teschner 2013),
which are not smoothing kernels: the cohesion spline C(r) changes sign (attractive beyond
about 0.27 H, repulsive closer), the adhesion kernel A(r) is zero inside H / 2.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

KERNEL_IDS = {"cubic": 0, "poly6": 1, "spiky": 2, "wendland": 3}
_PI = math.pi


def cubic_normalisation() -> np.float32:
    """The cubic spline's 3D normalisation sigma (W = sigma / H^3 f(r / H)): 8 / pi, as the
    float32 kernels compute it (``8.0 / wp.pi``). The native CPU loops
    (:mod:`embrun.sph.native_lists`) are generated with this constant."""
    return np.float32(8.0) / np.float32(_PI)


@wp.func
def kernel_w(r: float, H: float, kind: int) -> float:
    """Kernel value at distance r for support radius H."""
    if r >= H:
        return 0.0
    q = r / H
    H3 = H * H * H
    w = wp.float32(0.0)
    if kind == 0:  # cubic spline
        s = 8.0 / (wp.pi * H3)
        if q <= 0.5:
            w = s * (6.0 * q * q * q - 6.0 * q * q + 1.0)
        else:
            t = 1.0 - q
            w = s * 2.0 * t * t * t
    elif kind == 1:  # poly6
        d = H * H - r * r
        w = 315.0 / (64.0 * wp.pi * H3 * H3 * H3) * d * d * d
    elif kind == 2:  # spiky
        t = H - r
        w = 15.0 / (wp.pi * H3 * H3) * t * t * t
    else:  # Wendland C2
        t = 1.0 - q
        w = 21.0 / (2.0 * wp.pi * H3) * t * t * t * t * (1.0 + 4.0 * q)
    return w


@wp.func
def kernel_dw(r: float, H: float, kind: int) -> float:
    """Radial derivative dW/dr at distance r (<= 0 inside the support)."""
    if r >= H:
        return 0.0
    q = r / H
    H3 = H * H * H
    d = wp.float32(0.0)
    if kind == 0:
        s = 48.0 / (wp.pi * H3 * H)
        if q <= 0.5:
            d = s * q * (3.0 * q - 2.0)
        else:
            t = 1.0 - q
            d = -s * t * t
    elif kind == 1:
        e = H * H - r * r
        d = -945.0 / (32.0 * wp.pi * H3 * H3 * H3) * e * e * r
    elif kind == 2:
        t = H - r
        d = -45.0 / (wp.pi * H3 * H3) * t * t
    else:
        t = 1.0 - q
        d = -210.0 / (wp.pi * H3 * H) * q * t * t * t
    return d


@wp.func
def kernel_w_dwr(r: float, H: float, kind: int) -> wp.vec2:
    """(W(r), W'(r) / r) in one evaluation, for 0 < r < H (the neighbour-list build)."""
    inv_h = 1.0 / H
    q = r * inv_h
    inv_h3 = inv_h * inv_h * inv_h
    w = wp.float32(0.0)
    dwr = wp.float32(0.0)
    if kind == 0:  # cubic spline
        s = 8.0 / wp.pi * inv_h3
        if q <= 0.5:
            w = s * (6.0 * q * q * q - 6.0 * q * q + 1.0)
            dwr = 6.0 * s * inv_h * inv_h * (3.0 * q - 2.0)  # = s 6 q (3q - 2) / (H r)
        else:
            t = 1.0 - q
            w = s * 2.0 * t * t * t
            dwr = -6.0 * s * inv_h * t * t / r
    else:
        w = kernel_w(r, H, kind)
        dwr = kernel_dw(r, H, kind) / r
    return wp.vec2(w, dwr)


@wp.func
def kernel_grad(xij: wp.vec3, H: float, kind: int) -> wp.vec3:
    """Gradient of W(|xij|) with respect to x_i; zero at r = 0 and outside the support."""
    r = wp.length(xij)
    if r < 1.0e-9 * H or r >= H:
        return wp.vec3(0.0)
    return xij * (kernel_dw(r, H, kind) / r)


@wp.func
def cohesion_kernel(r: float, H: float) -> float:
    """Akinci et al. 2013 cohesion spline, support H:
    C(r) = 32 / (pi H^9) * (H - r)^3 r^3                  for H/2 < r < H,
                           2 (H - r)^3 r^3 - H^6 / 64       for 0 <= r <= H/2,
    and 0 beyond H."""
    if r >= H:
        return 0.0
    t = (H - r) * r
    c = t * t * t
    if 2.0 * r <= H:
        H3 = H * H * H
        c = 2.0 * c - H3 * H3 / 64.0
    H3 = H * H * H
    return 32.0 / (wp.pi * H3 * H3 * H3) * c


@wp.func
def adhesion_kernel(r: float, H: float) -> float:
    """Akinci et al. 2013 adhesion kernel, support H:
    A(r) = 0.007 / H^3.25 (-4 r^2 / H + 6 r - 2 H)^(1/4)   for H/2 < r < H, else 0."""
    if r >= H or 2.0 * r <= H:
        return 0.0
    return 0.007 / wp.pow(H, 3.25) * wp.pow(wp.max(-4.0 * r * r / H + 6.0 * r - 2.0 * H, 0.0), 0.25)


# ----------------------------------------------------------------------------- NumPy twin


def cohesion_numpy(r: np.ndarray, H: float) -> np.ndarray:
    """NumPy version of :func:`cohesion_kernel` (float64)."""
    r = np.asarray(r, dtype=np.float64)
    c = ((H - r) * r) ** 3
    c = np.where(2.0 * r <= H, 2.0 * c - H**6 / 64.0, c)
    return np.where(r < H, 32.0 / (_PI * H**9) * c, 0.0)


def adhesion_numpy(r: np.ndarray, H: float) -> np.ndarray:
    """NumPy version of :func:`adhesion_kernel` (float64)."""
    r = np.asarray(r, dtype=np.float64)
    inside = (2.0 * r > H) & (r < H)
    base = np.where(inside, -4.0 * r * r / H + 6.0 * r - 2.0 * H, 0.0)
    return np.where(inside, 0.007 / H**3.25 * np.clip(base, 0.0, None) ** 0.25, 0.0)


def w_numpy(r: np.ndarray, H: float, kernel: str) -> np.ndarray:
    """NumPy version of :func:`kernel_w` (float64)."""
    r = np.asarray(r, dtype=np.float64)
    q = r / H
    H3 = H**3
    inside = r < H
    if kernel == "cubic":
        t = np.clip(1.0 - q, 0.0, None)
        w = np.where(q <= 0.5, 6.0 * q**3 - 6.0 * q**2 + 1.0, 2.0 * t**3) * 8.0 / (_PI * H3)
    elif kernel == "poly6":
        w = 315.0 / (64.0 * _PI * H3**3) * np.clip(H * H - r * r, 0.0, None) ** 3
    elif kernel == "spiky":
        w = 15.0 / (_PI * H3 * H3) * np.clip(H - r, 0.0, None) ** 3
    elif kernel == "wendland":
        w = 21.0 / (2.0 * _PI * H3) * np.clip(1.0 - q, 0.0, None) ** 4 * (1.0 + 4.0 * q)
    else:
        raise ValueError(f"unknown kernel '{kernel}'; allowed: {', '.join(KERNEL_IDS)}")
    return np.where(inside, w, 0.0)


def dw_numpy(r: np.ndarray, H: float, kernel: str) -> np.ndarray:
    """NumPy version of :func:`kernel_dw`."""
    r = np.asarray(r, dtype=np.float64)
    q = r / H
    H3 = H**3
    t = np.clip(1.0 - q, 0.0, None)
    if kernel == "cubic":
        d = np.where(q <= 0.5, q * (3.0 * q - 2.0), -(t**2)) * 48.0 / (_PI * H3 * H)
    elif kernel == "poly6":
        d = -945.0 / (32.0 * _PI * H3**3) * np.clip(H * H - r * r, 0.0, None) ** 2 * r
    elif kernel == "spiky":
        d = -45.0 / (_PI * H3 * H3) * np.clip(H - r, 0.0, None) ** 2
    elif kernel == "wendland":
        d = -210.0 / (_PI * H3 * H) * q * t**3
    else:
        raise ValueError(f"unknown kernel '{kernel}'; allowed: {', '.join(KERNEL_IDS)}")
    return np.where(r < H, d, 0.0)


def grad_numpy(xij: np.ndarray, H: float, kernel: str) -> np.ndarray:
    """NumPy version of :func:`kernel_grad` for an (N, 3) array of x_i - x_j."""
    xij = np.asarray(xij, dtype=np.float64)
    r = np.linalg.norm(xij, axis=-1)
    safe = np.where(r > 1e-9 * H, r, 1.0)
    f = np.where(r > 1e-9 * H, dw_numpy(r, H, kernel) / safe, 0.0)
    return xij * f[..., None]


def lattice_density_sum(spacing: float, H: float, kernel: str) -> float:
    """Sum of W over a full cubic lattice of the given spacing around one of its nodes."""
    m = int(math.ceil(H / spacing))
    g = np.arange(-m, m + 1) * spacing
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    return float(np.sum(w_numpy(np.sqrt(x * x + y * y + z * z), H, kernel)))
