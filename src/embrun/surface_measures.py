"""Accuracy measures of a liquid run read from its frames: the free-surface height field, the
RMS difference of two runs' height fields, the crown of a drop into a pool, the surge front
of a dam break and the liquid volume. They compare a solver against another at the same
particle radius (the hybrid narrow-band solver against full DFSPH, issue 16).

A frame's liquid is its particles (fictitious particles left out: they are the grid's
pressure carriers, not liquid of their own) plus, where the frame holds one, the coarse
level set of the grid's liquid (:func:`embrun.io.grid_levelset.decode_levelset`), which
covers the columns and the depths that no particle holds.

Connected liquid (crown, surge front) is found on a voxel grid of about one and a half
particle diameters: voxels that hold a particle are liquid, and liquid connects through
faces, edges and corners (26 neighbours), so touching particles always connect and a
droplet connects only when its gap to the body is under a voxel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from embrun.io.grid_levelset import GridLevelSet, decode_levelset
from embrun.particles import ParticleKind

#: the vertical axis (gravity along -y in every scene)
UP = 1
#: voxel size of the connectivity search, in particle diameters
VOXEL_DIAMETERS = 1.5


def liquid_positions(frame: Any) -> np.ndarray:
    """The positions (N, 3) float64 of a frame's liquid particles: all but the fictitious ones."""
    x = np.asarray(frame.position, dtype=np.float64).reshape(-1, 3)
    if "kind" in frame:
        x = x[np.asarray(frame["kind"]) != int(ParticleKind.FICTITIOUS)]
    return x


@dataclass(frozen=True)
class Columns:
    """A horizontal grid of columns (x, z) of width ``cell`` from ``lower`` (x, z), ``shape``
    (nx, nz) of them; ``floor`` is the height of a column without liquid."""

    lower: np.ndarray
    cell: float
    shape: tuple[int, int]
    floor: float

    @classmethod
    def over(cls, lower: Any, upper: Any, cell: float) -> Columns:
        """The columns that tile the box ``lower``..``upper`` (3-vectors) horizontally, as many
        whole columns of about ``cell`` as fit (at least one per axis); the floor is the box's
        bottom."""
        lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
        if not cell > 0:
            raise ValueError(f"the column width must be > 0, got {cell}")
        span = hi[[0, 2]] - lo[[0, 2]]
        count = np.maximum(np.rint(span / cell).astype(np.int64), 1)
        width = float(np.min(span / count))
        return cls(lower=lo[[0, 2]], cell=width, shape=(int(count[0]), int(count[1])), floor=float(lo[UP]))

    def centres(self) -> np.ndarray:
        """The column centres (nx, nz, 2): x, z."""
        ax = [self.lower[a] + self.cell * (np.arange(n) + 0.5) for a, n in enumerate(self.shape)]
        return np.stack(np.meshgrid(*ax, indexing="ij"), -1)

    def index(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each point's column (flat index) and whether it lies over the columns."""
        ij = np.floor((positions[:, [0, 2]] - self.lower) / self.cell).astype(np.int64)
        inside = np.all((ij >= 0) & (ij < np.asarray(self.shape)), axis=1)
        flat = np.where(inside, ij[:, 0] * self.shape[1] + ij[:, 1], 0)
        return flat, inside


def _levelset_tops(levelset: GridLevelSet, xz: np.ndarray, floor: float) -> np.ndarray:
    """The top of the level set's liquid above each point ``xz`` (M, 2): the highest zero
    crossing of phi going up the column (linear between samples half a cell apart); the floor
    where the column holds no liquid."""
    if len(xz) == 0:
        return np.zeros(0)
    step = 0.5 * levelset.dx
    ys = np.arange(levelset.lower[UP], levelset.upper[UP] + 0.5 * step, step)
    pts = np.empty((len(xz), len(ys), 3))
    pts[:, :, 0] = xz[:, None, 0]
    pts[:, :, 1] = ys[None, :]
    pts[:, :, 2] = xz[:, None, 1]
    phi = levelset.sample(pts.reshape(-1, 3)).reshape(len(xz), len(ys)).astype(np.float64)
    inside = phi < 0
    tops = np.full(len(xz), floor)
    has = inside.any(axis=1)
    last = len(ys) - 1 - np.argmax(inside[:, ::-1], axis=1)  # highest liquid sample
    for m in np.nonzero(has)[0]:
        k = last[m]
        if k == len(ys) - 1:
            tops[m] = ys[k]
            continue
        a, b = phi[m, k], phi[m, k + 1]  # a < 0 <= b
        tops[m] = ys[k] + step * (-a / (b - a))
    return tops


def height_field(positions: np.ndarray, radius: float, columns: Columns,
                 levelset: GridLevelSet | None = None) -> np.ndarray:
    """The free-surface height (nx, nz) of a liquid over ``columns``: per column the top of
    its highest particle (centre + radius); a column without particles takes the top of the
    level set's liquid when ``levelset`` is given, else the floor."""
    x = np.asarray(positions, np.float64).reshape(-1, 3)
    flat, inside = columns.index(x)
    n = columns.shape[0] * columns.shape[1]
    top = np.full(n, -np.inf)
    np.maximum.at(top, flat[inside], x[inside, UP] + radius)
    empty = ~np.isfinite(top)
    top[empty] = columns.floor
    if levelset is not None and empty.any():
        top[empty] = _levelset_tops(levelset, columns.centres().reshape(-1, 2)[empty], columns.floor)
    return top.reshape(columns.shape)


def frame_heights(frame: Any, radius: float, columns: Columns) -> np.ndarray:
    """:func:`height_field` of a frame's liquid particles and its grid level set (if any)."""
    return height_field(liquid_positions(frame), radius, columns, decode_levelset(frame))


def matched_frames(a: Any, b: Any, t_end: float | None = None) -> list[tuple[int, int]]:
    """Pairs of frame indices of Sequences ``a`` and ``b`` at the same time (within a hundredth
    of ``a``'s frame interval), up to ``t_end``."""
    ta, tb = np.asarray(a.times(), np.float64), np.asarray(b.times(), np.float64)
    tol = 0.01 / float(a.fps)
    pairs = []
    for i, t in enumerate(ta):
        if t_end is not None and t > t_end + tol:
            break
        j = int(np.argmin(np.abs(tb - t))) if len(tb) else -1
        if j >= 0 and abs(tb[j] - t) <= tol:
            pairs.append((i, j))
    return pairs


@dataclass(frozen=True)
class SurfaceDifference:
    """RMS difference of two runs' height fields: over all matched frames and columns
    (``rms``), per frame (``per_frame``, at ``times``), in particle diameters."""

    rms: float
    per_frame: np.ndarray
    times: np.ndarray


def surface_rms(a: Any, b: Any, columns: Columns, t_end: float | None = None) -> SurfaceDifference:
    """The RMS difference of the height fields of Sequences ``a`` and ``b`` (the same particle
    radius: ``a``'s) over their matched frames up to ``t_end``, in particle diameters."""
    pairs = matched_frames(a, b, t_end)
    if not pairs:
        raise ValueError("the two runs have no frames at the same times")
    radius = float(a.particle_radius)
    sq, times = [], []
    for i, j in pairs:
        fa, fb = a[i], b[j]
        diff = frame_heights(fa, radius, columns) - frame_heights(fb, radius, columns)
        sq.append(float(np.mean(diff * diff)))
        times.append(fa.time)
    per = np.sqrt(np.asarray(sq)) / (2.0 * radius)
    return SurfaceDifference(rms=float(np.sqrt(np.mean(sq)) / (2.0 * radius)), per_frame=per,
                             times=np.asarray(times))


# --------------------------------------------------------------------- connected liquid


def _cube_min(labels: np.ndarray) -> np.ndarray:
    """The minimum over each voxel's 3 x 3 x 3 neighbourhood (separable along the axes)."""
    out = labels
    for a in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[a], hi[a] = slice(None, -1), slice(1, None)
        m = out.copy()
        np.minimum(m[tuple(lo)], out[tuple(hi)], out=m[tuple(lo)])
        np.minimum(m[tuple(hi)], out[tuple(lo)], out=m[tuple(hi)])
        out = m
    return out


def _face_min(labels: np.ndarray) -> np.ndarray:
    """The minimum over each voxel and its 6 face neighbours."""
    out = labels.copy()
    for a in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[a], hi[a] = slice(None, -1), slice(1, None)
        np.minimum(out[tuple(lo)], labels[tuple(hi)], out=out[tuple(lo)])
        np.minimum(out[tuple(hi)], labels[tuple(lo)], out=out[tuple(hi)])
    return out


def voxel_labels(occupied: np.ndarray, faces_only: bool = False) -> np.ndarray:
    """Connected-piece labels of the occupied voxels of a boolean grid (int64, equal within a
    piece; empty voxels get ``occupied.size``), joined through their 26 neighbours, or their 6
    face neighbours with ``faces_only``. Minimum-label propagation with pointer jumping: every
    occupied voxel starts with its own index and takes the smallest index among its occupied
    neighbours and its label's label until nothing changes."""
    empty = np.int64(occupied.size)
    labels = np.where(occupied, np.arange(occupied.size).reshape(occupied.shape), empty)
    grow = _face_min if faces_only else _cube_min
    while True:
        grown = np.where(occupied, grow(labels), empty)
        flat = grown.reshape(-1)
        grown = np.where(occupied, flat[np.minimum(grown, empty - 1)], empty)  # pointer jumping
        if np.array_equal(grown, labels):
            return labels
        labels = grown


def component_labels(positions: np.ndarray, radius: float) -> np.ndarray:
    """The connected piece of liquid each of ``positions`` (N, 3) belongs to (int64 labels,
    equal within a piece): voxels of :data:`VOXEL_DIAMETERS` diameters that hold a particle,
    joined through their 26 neighbours (see the module notes and :func:`voxel_labels`)."""
    x = np.asarray(positions, np.float64).reshape(-1, 3)
    if len(x) == 0:
        return np.zeros(0, np.int64)
    voxel = VOXEL_DIAMETERS * 2.0 * radius
    ijk = np.floor((x - x.min(0)) / voxel).astype(np.int64)
    occupied = np.zeros(tuple(int(v) for v in ijk.max(0) + 1), bool)
    occupied[tuple(ijk.T)] = True
    return voxel_labels(occupied)[tuple(ijk.T)]


def connected_mask(positions: np.ndarray, radius: float, seed: np.ndarray) -> np.ndarray:
    """Which of ``positions`` (N, 3) belong to the liquid connected to the particles ``seed``
    (boolean, N; see :func:`component_labels`)."""
    labels = component_labels(positions, radius)
    return np.isin(labels, labels[np.asarray(seed, bool)])


def largest_piece(positions: np.ndarray, radius: float) -> np.ndarray:
    """Which of ``positions`` belong to the connected piece of liquid with the most particles."""
    labels = component_labels(positions, radius)
    if len(labels) == 0:
        return np.zeros(0, bool)
    values, counts = np.unique(labels, return_counts=True)
    return labels == values[np.argmax(counts)]


@dataclass(frozen=True)
class Crown:
    """The crown of a drop into a pool above the pool's rest level (m): of the liquid connected
    to the pool (``connected``) and of all liquid, detached droplets included (``highest``)."""

    connected: float
    highest: float


def crown_height(positions: np.ndarray, radius: float, rest_level: float) -> Crown:
    """The crown in one frame: the highest particle top above ``rest_level``; connected = of
    the liquid connected to the pool (seeded by every particle below the rest level)."""
    x = np.asarray(positions, np.float64).reshape(-1, 3)
    if len(x) == 0:
        return Crown(connected=float("nan"), highest=float("nan"))
    top = x[:, UP] + radius - rest_level
    pool = connected_mask(x, radius, x[:, UP] < rest_level)
    return Crown(connected=float(top[pool].max()) if pool.any() else float("nan"), highest=float(top.max()))


def sequence_crown(seq: Any, rest_level: float, after: float) -> Crown:
    """The highest crown of a Sequence's frames from time ``after`` (the impact) on."""
    radius = float(seq.particle_radius)
    crowns = [crown_height(liquid_positions(f), radius, rest_level) for f in seq if f.time >= after - 1e-9]
    if not crowns:
        raise ValueError(f"the run has no frame from t = {after} s on")
    return Crown(connected=float(np.nanmax([c.connected for c in crowns])),
                 highest=float(np.nanmax([c.highest for c in crowns])))


def surge_front(positions: np.ndarray, radius: float, axis: int = 0, above: float | None = None) -> float:
    """The surge front of a dam break in one frame: the furthest particle edge (centre +
    radius) along ``axis`` of the largest connected piece of liquid (splashes and droplets
    ahead of it left out). With ``above`` only liquid whose centres lie higher than it counts
    (a dam break into a pool: the surge above the pool's surface)."""
    x = np.asarray(positions, np.float64).reshape(-1, 3)
    if above is not None:
        x = x[x[:, UP] > above]
    if len(x) == 0:
        return float("nan")
    body = largest_piece(x, radius)
    return float(x[body, axis].max() + radius)


def sequence_fronts(seq: Any, axis: int = 0,
                    above: float | tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The surge front of every frame of a Sequence: (times, fronts); ``above`` a pair of
    heights: :func:`mean_front` between them."""
    radius = float(seq.particle_radius)
    times, fronts = [], []
    for f in seq:
        times.append(f.time)
        x = liquid_positions(f)
        fronts.append(mean_front(x, radius, above, axis=axis) if isinstance(above, tuple)
                      else surge_front(x, radius, axis, above))
    return np.asarray(times), np.asarray(fronts)


def mean_front(positions: np.ndarray, radius: float, above: tuple[float, float], levels: int = 11,
               axis: int = 0) -> float:
    """The surge front averaged over ``levels`` heights evenly spaced in ``above`` = (low, high):
    the mean of :func:`surge_front` above each. For a tongue of liquid running over a pool this
    is the area of its profile between the two heights over their difference, which moves
    continuously with the tongue's shape; the front above a single height jumps by the length of
    any flat part of the tongue that lies at that height (a thin toe a fraction of a diameter
    either side of it). Heights with no liquid above them are left out (NaN if none has any)."""
    fronts = np.array([surge_front(positions, radius, axis, float(h)) for h in np.linspace(*above, levels)])
    return float(np.nanmean(fronts)) if np.isfinite(fronts).any() else float("nan")


# --------------------------------------------------------------------- volume


def liquid_volume(positions: np.ndarray, radius: float, levelset: GridLevelSet | None = None,
                  band_depth: float = 0.0) -> float:
    """The liquid volume of a frame (m^3): one lattice cell (2r)^3 per liquid particle, plus,
    with a level set, the points of a lattice of one diameter where the level set is liquid
    deeper than ``band_depth`` (the grid's part, below a hybrid run's band) and whose lattice
    cell holds no particle."""
    x = np.asarray(positions, np.float64).reshape(-1, 3)
    d = 2.0 * radius
    count = len(x)
    if levelset is not None:
        count += len(levelset.liquid_points(d, below=band_depth, taken=x))
    return float(count * d**3)


def frame_volume(frame: Any, radius: float, band_depth: float = 0.0) -> float:
    """:func:`liquid_volume` of a frame's liquid particles and its grid level set (if any)."""
    return liquid_volume(liquid_positions(frame), radius, decode_levelset(frame), band_depth)


# --------------------------------------------------------------------- band cover


@dataclass
class BandCover:
    """How well a narrow band of particles covers the liquid near its surface (metres).

    ``near`` liquid voxels lie within ``width`` - one diameter of the air; ``holes`` of them
    hold no particle, nor do their six face neighbours (an empty patch wider than a particle
    spacing, down to the grid's liquid); ``deepest`` is the largest depth of a particle."""

    near: int
    holes: int
    deepest: float


def _face_neighbours(mask: np.ndarray) -> np.ndarray:
    """``mask`` or any of its six face neighbours (outside the array reads False)."""
    out = mask.copy()
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        out[tuple(lo)] |= mask[tuple(hi)]
        out[tuple(hi)] |= mask[tuple(lo)]
    return out


def _distances(points: np.ndarray, targets: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Euclidean distance from each point to its nearest target (brute force, in chunks)."""
    if len(targets) == 0:
        return np.full(len(points), np.inf)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk]
        out[s:s + chunk] = np.sqrt(((p[:, None, :] - targets[None, :, :]) ** 2).sum(-1).min(axis=1))
    return out


def band_cover(positions: np.ndarray, radius: float, width: float, lower: Any, upper: Any,
               levelset: GridLevelSet | None = None, grid_margin: float = 0.5) -> BandCover:
    """:class:`BandCover` of the particles at ``positions`` over the liquid they and the grid's
    ``levelset`` hold, in the domain box ``lower`` .. ``upper``, on voxels of one diameter.

    Liquid voxels hold a particle or have the level set below -``grid_margin`` diameters at
    their centre (the trilinear level set of coarse cells rounds a band's steps and corners by
    about that much: that is no hole); air voxels are the others inside the domain (the
    domain's walls are not air). The depth of a point is its distance to the nearest air voxel
    next to the liquid, less half a voxel (the surface lies between their centres)."""
    d = 2.0 * radius
    lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    dims = np.maximum(1, np.round((hi - lo) / d).astype(np.int64))
    x = np.asarray(positions, np.float64).reshape(-1, 3)
    occupied = np.zeros(tuple(dims), bool)
    cells = np.clip(np.floor((x - lo) / d).astype(np.int64), 0, dims - 1)
    occupied[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    centres = lo + d * (np.indices(tuple(dims)).reshape(3, -1).T + 0.5)
    liquid = occupied.copy()
    if levelset is not None:
        liquid |= (levelset.sample(centres) < -grid_margin * d).reshape(tuple(dims))
    interface = ~liquid & _face_neighbours(liquid)
    air = centres[interface.ravel()]
    depth = np.full(liquid.size, np.inf)
    depth[liquid.ravel()] = _distances(centres[liquid.ravel()], air) - 0.5 * d
    near = liquid & (depth.reshape(tuple(dims)) < width - d)
    holes = near & ~_face_neighbours(occupied)
    deepest = float(_distances(x, air).max() - 0.5 * d) if len(x) else 0.0
    return BandCover(int(near.sum()), int(holes.sum()), deepest)
