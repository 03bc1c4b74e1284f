"""Small waves on the calm parts of a liquid surface: a height field over a horizontal grid,
advanced by the damped wave equation, with droplet impacts as sources (issue 17).

The equation (per cell of an active, quasi-static part of the surface)::

    d2h/dt2 = c^2 lap h - gamma dh/dt + sources

h is the surface's vertical displacement (m) at the cell centres ``lo + (i + 1/2) cell``.

**Scheme.** Leapfrog with the velocity at half steps and the damping centred in time
(semi-implicit, so any damping is stable)::

    v+ (1 + gamma tau/2) = v- (1 - gamma tau/2) + tau c^2 lap h
    h+ = h + tau v+

with the 5-point Laplacian. :meth:`HeightFieldWaves.step` splits a step into equal sub-steps
``tau <= courant cell / c`` (``courant <= 1/sqrt(2)``, the scheme's 2-D stability limit). The
discrete energy (:meth:`HeightFieldWaves.energy`)

    E = 1/2 sum v^2 dA + 1/2 c^2 <K h, h - tau v> dA,   K = -lap (positive semi-definite)

is positive below that limit, and each sub-step lowers it by ``1/2 sum gamma tau (v+ + v-)^2/2
dA`` (zero without damping): it never grows without sources. A step whose sub-step differs
from the last first moves the half-step velocity to the new half step (``v += (tau1 - tau2)/2
dv/dt``, second order): the energy with the velocity at whole steps is kept; the discrete
energy above moves by ``c^4 |K h|^2 (tau1^2 - tau2^2) / 8 dA``. Averaged over a period the
kinetic and potential parts are equal, so ``dE/dt = -gamma sum v^2 dA`` gives
``E ~ exp(-gamma t)``, and the amplitude decays as ``exp(-gamma t / 2)``.

**Borders.** The Laplacian of an active cell counts only its active neighbours: the domain's
border and the border of the active region reflect (no flux across them; the symmetric
operator is what keeps the energy from growing). ``border="absorb"`` adds a sponge along the
domain's border: a damping that rises smoothly (quadratically) over ``absorb_width`` cells, so
that waves leave the domain (an open sea) instead of coming back (a pool's walls).

**Inactive cells** (:meth:`HeightFieldWaves.set_active`: where the bulk surface moves fast)
carry no waves: their velocity is zero and their height relaxes to 0 with the time constant
``relax_time``, so a wave does not vanish from the output in one frame.

**Sources** (:meth:`HeightFieldWaves.add_sources`): a vertical impulse ``p`` (momentum per
unit density, m^4/s: a droplet's volume times its vertical velocity, negative downwards) is
shared by the liquid down to ``source_depth`` below the surface and spread over the active
cells within ``source_radius`` by the smooth kernel ``(1 - r^2/R^2)^3``, normalised on the grid
so that ``sum dv dA = p / source_depth`` exactly: an instantaneous change of dh/dt.

**Physical defaults** (:func:`droplet_wave_defaults`): capillary-gravity waves at a wavelength
of a few droplet diameters, the phase speed from the dispersion relation
``omega^2 = (g k + sigma k^3 / rho) tanh(k d)`` (:func:`capillary_gravity_speed`) and the damping
from viscosity (:func:`viscous_damping`: Lamb's amplitude decay ``exp(-2 nu k^2 t)`` of a wave
on a viscous liquid is the equation's ``exp(-gamma t / 2)`` for ``gamma = 4 nu k^2``). The wave
equation has one speed: the waves it makes are those of the design wavelength, without the
dispersion of real ripples.

Heights and velocities are float64: the grid is small, and the energy argument above then
holds to rounding over long runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from embrun.backend import resolve_device
from embrun.errors import SceneError
from embrun.launch import launch
from embrun.param_groups import ParamGroup, flatten_groups

#: standard gravity (m/s^2), and water's surface tension (N/m), density (kg/m^3) and
#: kinematic viscosity (m^2/s) near 20 C
GRAVITY = 9.81
WATER_SURFACE_TENSION = 0.0728
WATER_DENSITY = 1000.0
WATER_VISCOSITY = 1.0e-6

#: the largest stable Courant number c tau / cell of the 2-D 5-point leapfrog
MAX_COURANT = 1.0 / math.sqrt(2.0)
#: the most cells a height field may have (five float64 arrays of them live on the device)
MAX_CELLS = 2**26
#: footprint cells spread per batch of sources (bounds add_sources' scratch)
_SPREAD_BATCH = 2**22


# ---------------------------------------------------------------- physical defaults


def capillary_gravity_speed(
    wavelength: float,
    depth: float = math.inf,
    gravity: float = GRAVITY,
    surface_tension: float = WATER_SURFACE_TENSION,
    density: float = WATER_DENSITY,
) -> float:
    """Phase speed omega/k (m/s) of a capillary-gravity wave of ``wavelength`` (m) on liquid of
    ``depth`` (m): ``omega^2 = (g k + sigma k^3 / rho) tanh(k d)``."""
    _positive("wavelength", wavelength)
    _positive("depth", depth, allow_inf=True)
    k = 2.0 * math.pi / wavelength
    omega2 = (gravity * k + surface_tension * k**3 / density) * math.tanh(k * depth)
    return math.sqrt(omega2) / k


def viscous_damping(wavelength: float, viscosity: float = WATER_VISCOSITY) -> float:
    """The wave equation's gamma (1/s) for a wave of ``wavelength`` (m) on a liquid of kinematic
    ``viscosity`` (m^2/s): ``4 nu k^2`` (Lamb: the amplitude decays as ``exp(-2 nu k^2 t)``,
    which is the damped wave equation's ``exp(-gamma t / 2)``)."""
    _positive("wavelength", wavelength)
    _positive("viscosity", viscosity, allow_zero=True)
    k = 2.0 * math.pi / wavelength
    return 4.0 * viscosity * k * k


@dataclass(frozen=True)
class WaveDefaults:
    """Wave parameters for droplets of one size (SI units); ``wave_speed``, ``damping`` and
    ``cell`` are :class:`HeightFieldWaves`'s arguments."""

    wavelength: float
    wave_speed: float
    damping: float
    cell: float


def droplet_wave_defaults(
    droplet_diameter: float,
    diameters_per_wavelength: float = 4.0,
    cells_per_wavelength: float = 8.0,
    depth: float = math.inf,
    gravity: float = GRAVITY,
    surface_tension: float = WATER_SURFACE_TENSION,
    density: float = WATER_DENSITY,
    viscosity: float = WATER_VISCOSITY,
) -> WaveDefaults:
    """The waves droplets of ``droplet_diameter`` (m) raise: wavelength a few diameters
    (``diameters_per_wavelength``), its capillary-gravity phase speed and viscous damping, and
    a grid that resolves it with ``cells_per_wavelength`` cells. Water's defaults: droplets of
    8 mm give a 3.2 cm wave at about 0.25 m/s (near the capillary-gravity minimum), a damping of
    about 0.15 /s and 4 mm cells."""
    _positive("droplet_diameter", droplet_diameter)
    _positive("diameters_per_wavelength", diameters_per_wavelength)
    _positive("cells_per_wavelength", cells_per_wavelength)
    wavelength = droplet_diameter * diameters_per_wavelength
    return WaveDefaults(
        wavelength=wavelength,
        wave_speed=capillary_gravity_speed(wavelength, depth, gravity, surface_tension, density),
        damping=viscous_damping(wavelength, viscosity),
        cell=wavelength / cells_per_wavelength,
    )


def _positive(name: str, value: float, allow_zero: bool = False, allow_inf: bool = False) -> float:
    """``value`` as a float, or SceneError naming ``name`` where it is not a finite positive
    number (or zero, or infinite, where allowed)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"must be a number, got {value!r}", param=name) from None
    if math.isnan(x) or (math.isinf(x) and not (allow_inf and x > 0)):
        raise SceneError(f"must be finite, got {value!r}", param=name)
    if x < 0 or (x == 0 and not allow_zero):
        raise SceneError(f"must be {'>= 0' if allow_zero else '> 0'}, got {value!r}", param=name)
    return x


# ---------------------------------------------------------------- kernels


class WaveGrid(ParamGroup):
    """What the stencil reads: the grid's second dimension, the heights, the active flags and
    the damping per cell."""

    nz: int
    h: wp.array(dtype=wp.float64)
    active: wp.array(dtype=wp.int8)
    gamma: wp.array(dtype=wp.float64)


@wp.func
def _pull(h: wp.array(dtype=wp.float64), active: wp.array(dtype=wp.int8), j: int, hi: wp.float64) -> wp.float64:
    """h[j] - hi for an active neighbour j; 0 for an inactive one (no flux: reflection)."""
    if active[j] != wp.int8(0):
        return h[j] - hi
    return wp.float64(0.0)


@wp.func
@flatten_groups
def _neighbour_sum(g: WaveGrid, i: int) -> wp.float64:
    """sum over the active neighbours j of cell i of h[j] - h[i]: cell^2 times the 5-point
    Laplacian with no flux to inactive cells or across the grid's border."""
    nx = g.h.shape[0] // g.nz
    hi = g.h[i]
    ix = i // g.nz
    iz = i - ix * g.nz
    s = wp.float64(0.0)
    if ix > 0:
        s += _pull(g.h, g.active, i - g.nz, hi)
    if ix < nx - 1:
        s += _pull(g.h, g.active, i + g.nz, hi)
    if iz > 0:
        s += _pull(g.h, g.active, i - 1, hi)
    if iz < g.nz - 1:
        s += _pull(g.h, g.active, i + 1, hi)
    return s


@wp.kernel
@flatten_groups
def _wave_substep(
    start: int,
    g: WaveGrid,
    v: wp.array(dtype=wp.float64),
    coefs: wp.vec3d,
    h_out: wp.array(dtype=wp.float64),
    v_out: wp.array(dtype=wp.float64),
):
    # Damped wave equation, leapfrog with centred damping:
    # v+ (1 + gamma tau/2) = v- (1 - gamma tau/2) + tau c^2 lap h ;  h+ = h + tau v+
    # coefs: (c^2 tau / cell^2, tau, the inactive cells' relaxation factor per sub-step)
    i = wp.tid() + start
    hi = g.h[i]
    if g.active[i] == wp.int8(0):
        # calm no longer: no waves, the height relaxes to 0
        v_out[i] = wp.float64(0.0)
        h_out[i] = hi * coefs[2]
        return
    a = g.gamma[i] * coefs[1] * wp.float64(0.5)
    vn = ((wp.float64(1.0) - a) * v[i] + coefs[0] * _neighbour_sum(g, i)) / (wp.float64(1.0) + a)
    v_out[i] = vn
    h_out[i] = hi + coefs[1] * vn


@wp.kernel
@flatten_groups
def _resync_velocity(start: int, g: WaveGrid, v: wp.array(dtype=wp.float64), coefs: wp.vec2d,
                     v_out: wp.array(dtype=wp.float64)):
    # A new sub-step: the half-step velocity v(t - tau1/2) becomes v(t - tau2/2),
    # v += (tau1 - tau2)/2 (c^2 lap h - gamma v); coefs: (c^2 / cell^2, (tau1 - tau2) / 2)
    i = wp.tid() + start
    vi = v[i]
    if g.active[i] != wp.int8(0):
        vi += coefs[1] * (coefs[0] * _neighbour_sum(g, i) - g.gamma[i] * vi)
    v_out[i] = vi


@wp.kernel
def _add_velocity(start: int, dv: wp.array(dtype=wp.float64), v: wp.array(dtype=wp.float64)):
    i = wp.tid() + start
    v[i] = v[i] + dv[i]


# ---------------------------------------------------------------- the height field


class HeightFieldWaves:
    """The damped wave equation on a height field over the horizontal rectangle [lo, hi]
    (module notes: scheme, borders, sources, energy).

    ``lo``, ``hi``: corners in the two horizontal axes (the axes other than ``up_axis``, in
    increasing order: x and z for y up); ``cell``: grid spacing (m), the grid covers the
    rectangle with ``ceil((hi - lo) / cell)`` cells per axis; ``wave_speed`` c (m/s);
    ``damping`` gamma (1/s; energy ~ exp(-gamma t)). Keywords: ``courant`` (sub-step
    c tau / cell, at most 1/sqrt(2)); ``border`` "reflect" or "absorb" and ``absorb_width``
    (cells of the sponge); ``source_radius`` (m, default 3 cells) and ``source_depth`` (m,
    default the source radius: an impact moves liquid about as deep as it is wide);
    ``relax_time`` (s, default 8 cells / c, one period of a wave of 8 cells) of inactive
    cells. Every cell starts active and flat.
    """

    def __init__(
        self,
        lo: tuple[float, float],
        hi: tuple[float, float],
        cell: float,
        wave_speed: float,
        damping: float,
        device: str = "cpu",
        up_axis: int = 1,
        *,
        courant: float = 0.5,
        border: str = "reflect",
        absorb_width: int = 8,
        source_radius: float | None = None,
        source_depth: float | None = None,
        relax_time: float | None = None,
    ) -> None:
        self.cell = _positive("cell", cell)
        self.wave_speed = _positive("wave_speed", wave_speed)
        self.damping = _positive("damping", damping, allow_zero=True)
        self.courant = _positive("courant", courant)
        if self.courant > MAX_COURANT:
            raise SceneError(f"must be <= 1/sqrt(2) = {MAX_COURANT:.4f} (stability), got {courant}", param="courant")
        if up_axis not in (0, 1, 2):
            raise SceneError(f"must be 0, 1 or 2, got {up_axis!r}", param="up_axis")
        self.up_axis = int(up_axis)
        #: the two horizontal axes of 3-D points, in the order of lo/hi and of xz arguments
        self.horizontal_axes = tuple(a for a in range(3) if a != self.up_axis)
        self.lo = np.array([_coordinate("lo", x) for x in _pair("lo", lo)], dtype=np.float64)
        hi_ = np.array([_coordinate("hi", x) for x in _pair("hi", hi)], dtype=np.float64)
        if not np.all(hi_ > self.lo):
            raise SceneError(f"must be greater than lo {tuple(self.lo)} on both axes, got {tuple(hi_)}", param="hi")
        counts = np.ceil((hi_ - self.lo) / self.cell - 1e-9)
        self.shape = (int(max(1, counts[0])), int(max(1, counts[1])))
        self.nx, self.nz = self.shape
        if self.nx * self.nz > MAX_CELLS:
            raise SceneError(f"gives {self.nx} x {self.nz} cells, more than {MAX_CELLS}: use larger ones", param="cell")
        self.hi = self.lo + self.cell * np.array(self.shape, dtype=np.float64)
        self.source_radius = _positive("source_radius", 3.0 * self.cell if source_radius is None else source_radius)
        if self.source_radius > 64 * self.cell:
            raise SceneError(f"must be at most 64 cells ({64 * self.cell}), got {source_radius}", param="source_radius")
        self.source_depth = _positive("source_depth", self.source_radius if source_depth is None else source_depth)
        self.relax_time = _positive(
            "relax_time", 8.0 * self.cell / self.wave_speed if relax_time is None else relax_time
        )
        self.device = resolve_device(device)
        gamma = np.full(self.shape, self.damping, dtype=np.float64)
        if border == "absorb":
            gamma += _sponge(self.shape, int(absorb_width), self.wave_speed, self.cell)
        elif border != "reflect":
            raise SceneError(f"must be 'reflect' or 'absorb', got {border!r}", param="border")
        self.border = border
        n = self.nx * self.nz
        self._gamma = wp.array(gamma.ravel(), dtype=wp.float64, device=self.device)
        self._h = wp.zeros(n, dtype=wp.float64, device=self.device)
        self._v = wp.zeros(n, dtype=wp.float64, device=self.device)
        self._h2 = wp.zeros(n, dtype=wp.float64, device=self.device)
        self._v2 = wp.zeros(n, dtype=wp.float64, device=self.device)
        self._active_host = np.ones(self.shape, dtype=bool)
        self._active = wp.array(np.ones(n, dtype=np.int8), dtype=wp.int8, device=self.device)
        #: seconds simulated; the last sub-step (0 before the first step)
        self.time = 0.0
        self.last_substep = 0.0
        #: total impulse (m^4/s) of sources that fell on no active cell
        self.dropped_impulse = 0.0

    @classmethod
    def for_droplets(
        cls,
        lo: tuple[float, float],
        hi: tuple[float, float],
        droplet_diameter: float,
        device: str = "cpu",
        up_axis: int = 1,
        **kwargs,
    ) -> HeightFieldWaves:
        """Water waves at the scale of droplets of ``droplet_diameter`` (m):
        :func:`droplet_wave_defaults`' speed, damping and cell; ``kwargs`` as the constructor's
        keywords."""
        d = droplet_wave_defaults(droplet_diameter)
        return cls(lo, hi, d.cell, d.wave_speed, d.damping, device, up_axis, **kwargs)

    # ------------------------------------------------------------ state

    @property
    def height(self) -> np.ndarray:
        """h (m) per cell, (nx, nz), a copy."""
        return self._h.numpy().reshape(self.shape).copy()

    @property
    def velocity(self) -> np.ndarray:
        """dh/dt (m/s) per cell, (nx, nz), a copy; leapfrog's velocity, half the last sub-step
        behind the height."""
        return self._v.numpy().reshape(self.shape).copy()

    @property
    def active(self) -> np.ndarray:
        """The active (quasi-static) cells, (nx, nz) bool, a copy."""
        return self._active_host.copy()

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """The horizontal coordinates of the cell centres along each axis, (nx,) and (nz,)."""
        return tuple(self.lo[a] + (np.arange(n) + 0.5) * self.cell for a, n in enumerate(self.shape))

    def energy(self) -> float:
        """The scheme's discrete energy ``1/2 sum v^2 dA + 1/2 c^2 <K h, h - tau v> dA``
        (m^4/s^2: per unit areal density per metre of height), over the active cells; it never
        grows from one sub-step to the next while the sub-step stays (module notes)."""
        h = self._h.numpy().reshape(self.shape).astype(np.float64)
        v = self._v.numpy().reshape(self.shape).astype(np.float64)
        prev = h - self.last_substep * v
        act = self._active_host
        dA = self.cell * self.cell
        kinetic = 0.5 * float(np.sum(np.where(act, v * v, 0.0))) * dA
        # <K h, g> dA = sum over active-active edges of (h_a - h_b)(g_a - g_b) (dA / cell^2 = 1)
        potential = 0.0
        for axis in (0, 1):
            both = _pairs(act, axis, np.logical_and)
            dh = np.diff(h, axis=axis)
            dg = np.diff(prev, axis=axis)
            potential += float(np.sum(np.where(both, dh * dg, 0.0)))
        return kinetic + 0.5 * self.wave_speed**2 * potential

    def state(self) -> dict[str, np.ndarray]:
        """Everything :meth:`restore` needs to go on bitwise as if uninterrupted (checkpoints)."""
        return {
            "height": self.height,
            "velocity": self.velocity,
            "active": self.active,
            "clock": np.array([self.time, self.last_substep, self.dropped_impulse], dtype=np.float64),
        }

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Take back a :meth:`state` of a height field of this grid."""
        for key in ("height", "velocity", "active"):
            if np.shape(state.get(key)) != self.shape:
                raise SceneError(f"'{key}' must have the grid's shape {self.shape}", param="state")
        if np.shape(state.get("clock")) != (3,):
            raise SceneError("'clock' must hold time, last sub-step and dropped impulse", param="state")
        self._active_host = np.asarray(state["active"], dtype=bool).copy()
        self._active.assign(wp.array(self._active_host.ravel().astype(np.int8), dtype=wp.int8, device=self.device))
        for key, arr in (("height", self._h), ("velocity", self._v)):
            arr.assign(wp.array(np.asarray(state[key], dtype=np.float64).ravel(), dtype=wp.float64, device=self.device))
        self.time, self.last_substep, self.dropped_impulse = (float(x) for x in state["clock"])

    def set_active(self, mask: np.ndarray) -> None:
        """Where waves run: (nx, nz) bools, True on the quasi-static surface. Cells that turn
        inactive lose their velocity and their height relaxes to 0 from then on; cells that
        turn active start from the height they have, at rest."""
        m = np.asarray(mask)
        if m.shape != self.shape:
            raise SceneError(f"must have the grid's shape {self.shape}, got {m.shape}", param="mask")
        m = m.astype(bool)
        changed = m != self._active_host
        if not np.any(changed):
            return
        v = self._v.numpy().reshape(self.shape).copy()
        v[changed] = 0.0
        self._v.assign(wp.array(v.ravel(), dtype=wp.float64, device=self.device))
        self._active_host = m.copy()
        self._active.assign(wp.array(m.ravel().astype(np.int8), dtype=wp.int8, device=self.device))

    # ------------------------------------------------------------ sources

    def add_sources(self, xz: np.ndarray, impulse: np.ndarray) -> None:
        """Impacts now: at horizontal positions ``xz`` (N, 2), vertical impulses ``impulse``
        (N,), momentum per unit density (m^4/s; a droplet's volume times its vertical velocity,
        negative downwards). Each changes dh/dt over the active cells within source_radius, by
        ``sum dv dA = impulse / source_depth``; one that reaches no active cell is dropped
        (counted in ``dropped_impulse``)."""
        pts = np.asarray(xz, dtype=np.float64)
        p = np.asarray(impulse, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise SceneError(f"must be an (N, 2) array of horizontal positions, got shape {pts.shape}", param="xz")
        if p.shape != (pts.shape[0],):
            raise SceneError(f"must be an (N,) array, one per xz point ({pts.shape[0]}), got {p.shape}",
                             param="impulse")
        if not np.all(np.isfinite(pts)):
            raise SceneError("must be finite", param="xz")
        if not np.all(np.isfinite(p)):
            raise SceneError("must be finite", param="impulse")
        near = np.all((pts > self.lo - self.source_radius) & (pts < self.hi + self.source_radius), axis=1)
        self.dropped_impulse += float(np.sum(np.abs(p[~near])))
        keep = near & (p != 0.0)
        if not np.any(keep):
            return
        pts, p = pts[keep], p[keep]
        per_source = (2 * math.ceil(self.source_radius / self.cell) + 1) ** 2
        batch = max(1, _SPREAD_BATCH // per_source)
        dv = np.zeros(self.shape, dtype=np.float64)
        for b in range(0, len(p), batch):
            self.dropped_impulse += self._spread(pts[b : b + batch], p[b : b + batch], dv)
        launch(_add_velocity, dv.size, [wp.array(dv.ravel(), dtype=wp.float64, device=self.device), self._v],
               self.device, gather=True)

    def _spread(self, pts: np.ndarray, p: np.ndarray, dv: np.ndarray) -> float:
        """Add to ``dv`` the velocity change per cell of impulses ``p`` at ``pts`` (kernel
        (1 - r^2/R^2)^3, normalised over each source's active cells); the impulse that found
        none."""
        R, dx = self.source_radius, self.cell
        reach = int(math.ceil(R / dx))
        offsets = np.arange(-reach, reach + 1)
        # the cell holding each source, and the cells of its footprint: (N, F) indices
        base = np.floor((pts - self.lo) / dx).astype(np.int64)
        ox, oz = np.meshgrid(offsets, offsets, indexing="ij")
        ix = base[:, :1] + ox.ravel()[None, :]
        iz = base[:, 1:] + oz.ravel()[None, :]
        inside = (ix >= 0) & (ix < self.nx) & (iz >= 0) & (iz < self.nz)
        ixc, izc = np.clip(ix, 0, self.nx - 1), np.clip(iz, 0, self.nz - 1)
        cx = self.lo[0] + (ixc + 0.5) * dx
        cz = self.lo[1] + (izc + 0.5) * dx
        q2 = ((cx - pts[:, :1]) ** 2 + (cz - pts[:, 1:]) ** 2) / (R * R)
        w = np.where(inside & self._active_host[ixc, izc] & (q2 < 1.0), (1.0 - np.minimum(q2, 1.0)) ** 3, 0.0)
        total = w.sum(axis=1)
        hit = total > 0.0
        dropped = float(np.sum(np.abs(p[~hit])))
        scale = np.zeros_like(p)
        scale[hit] = p[hit] / (self.source_depth * total[hit] * dx * dx)
        np.add.at(dv, (ixc.ravel(), izc.ravel()), (w * scale[:, None]).ravel())
        return dropped

    # ------------------------------------------------------------ time

    def substeps(self, dt: float) -> int:
        """How many equal sub-steps ``step(dt)`` takes (each at most courant cell / c)."""
        return max(1, math.ceil(dt * self.wave_speed / (self.courant * self.cell) - 1e-12))

    def step(self, dt: float) -> None:
        """Advance by ``dt`` seconds in equal stable sub-steps."""
        dt = _positive("dt", dt, allow_zero=True)
        if dt == 0.0:
            return
        n = self.substeps(dt)
        tau = dt / n
        c2 = self.wave_speed**2 / (self.cell * self.cell)
        size = self.nx * self.nz
        if self.last_substep not in (0.0, tau):
            launch(_resync_velocity, size,
                   [*self._grid(), self._v, wp.vec2d(c2, 0.5 * (self.last_substep - tau)), self._v2],
                   self.device, gather=True)
            self._v, self._v2 = self._v2, self._v
        coefs = wp.vec3d(c2 * tau, tau, math.exp(-tau / self.relax_time))
        for _ in range(n):
            launch(_wave_substep, size, [*self._grid(), self._v, coefs, self._h2, self._v2], self.device, gather=True)
            self._h, self._h2 = self._h2, self._h
            self._v, self._v2 = self._v2, self._v
        self.time += dt
        self.last_substep = tau

    def _grid(self) -> list:
        return WaveGrid.pack(nz=self.nz, h=self._h, active=self._active, gamma=self._gamma)

    # ------------------------------------------------------------ reading it

    def sample(self, xz: np.ndarray) -> np.ndarray:
        """h at horizontal positions ``xz`` (N, 2), bilinear between cell centres (the border
        cells' value out to the grid's edge), 0 outside the grid."""
        return self.sample_field(self._h.numpy().reshape(self.shape), xz)

    def active_weight(self, xz: np.ndarray) -> np.ndarray:
        """The active mask at ``xz`` (N, 2), bilinear: 1 inside the active region, 0 outside it
        and outside the grid, a ramp over a cell at its border."""
        return self.sample_field(self._active_host.astype(np.float64), xz)

    def sample_field(self, field: np.ndarray, xz: np.ndarray) -> np.ndarray:
        """A (nx, nz) field at ``xz`` (N, 2), bilinear between cell centres, 0 outside the grid."""
        pts = np.asarray(xz, dtype=np.float64).reshape(-1, 2)
        f = np.asarray(field, dtype=np.float64)
        u = (pts - self.lo) / self.cell - 0.5
        idx = []
        for a, n in enumerate(self.shape):
            i0 = np.clip(np.floor(u[:, a]).astype(np.int64), 0, max(n - 2, 0))
            t = np.clip(u[:, a] - i0, 0.0, 1.0) if n > 1 else np.zeros(len(pts))
            idx.append((i0, np.minimum(i0 + 1, n - 1), t))
        (x0, x1, tx), (z0, z1, tz) = idx
        out = (f[x0, z0] * (1 - tx) * (1 - tz) + f[x1, z0] * tx * (1 - tz)
               + f[x0, z1] * (1 - tx) * tz + f[x1, z1] * tx * tz)
        outside = np.any((pts < self.lo) | (pts > self.hi), axis=1)
        return np.where(outside, 0.0, out)


def _pair(name: str, value: tuple[float, float]) -> tuple[float, float]:
    try:
        a, b = value
    except (TypeError, ValueError):
        raise SceneError(f"must be two horizontal coordinates, got {value!r}", param=name) from None
    return a, b


def _coordinate(name: str, value: float) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"must be numbers, got {value!r}", param=name) from None
    if not math.isfinite(x):
        raise SceneError(f"must be finite, got {value!r}", param=name)
    return x


def _pairs(mask: np.ndarray, axis: int, op) -> np.ndarray:
    """``op`` of the mask on each pair of neighbouring cells along ``axis``."""
    a = mask.take(range(mask.shape[axis] - 1), axis=axis)
    b = mask.take(range(1, mask.shape[axis]), axis=axis)
    return op(a, b)


def _sponge(shape: tuple[int, int], width: int, wave_speed: float, cell: float) -> np.ndarray:
    """Extra damping (1/s) along the border of the grid: ``gamma_max (1 - d / width)^2`` at d cells
    from the border, gamma_max such that a wave crossing the sponge and back loses its amplitude
    by a factor ~e^-4 (the ramp is gentle enough that little reflects at its start)."""
    if width < 1:
        raise SceneError(f"must be >= 1 cell, got {width}", param="absorb_width")
    d = np.minimum.reduce(np.meshgrid(
        np.minimum(np.arange(shape[0]), shape[0] - 1 - np.arange(shape[0])),
        np.minimum(np.arange(shape[1]), shape[1] - 1 - np.arange(shape[1])), indexing="ij"))
    ramp = np.clip(1.0 - d / width, 0.0, 1.0) ** 2
    # amplitude ~ exp(-int gamma/2 dt); the ramp's integral over the width is width/3 cells,
    # crossed twice at speed c: exp(-gamma_max width cell / (3 c)) = e^-4
    gamma_max = 12.0 * wave_speed / (width * cell)
    return gamma_max * ramp
