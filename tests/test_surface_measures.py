"""The accuracy measures of embrun.surface_measures on synthetic frames whose answers are known:
heights of a tilted surface (particles and level set), the RMS of two fields that differ by a
known amount, a crown with a detached droplet above it, a surge front with a droplet ahead of
it, and the volume of a lattice block split between particles and a level set."""

import numpy as np
import pytest

from embrun.io.grid_levelset import GridLevelSet
from embrun.particles import ParticleKind
from embrun.surface_measures import (
    Columns,
    band_cover,
    component_labels,
    connected_mask,
    crown_height,
    height_field,
    largest_piece,
    liquid_positions,
    liquid_volume,
    mean_front,
    surface_rms,
    surge_front,
)

R = 0.01
D = 2 * R


def _lattice(lo, hi, d=D):
    """Particle centres of a cubic lattice of spacing d filling the box lo..hi."""
    axes = [np.arange(a + 0.5 * d, b - 0.25 * d, d) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def _tilted(slope=0.25, h0=0.2, width=0.4):
    """Lattice columns of one diameter, each filled up to the lattice layer under
    h0 + slope x at its centre: the known top of each column (centre + r) is returned too."""
    cols = []
    tops = {}
    for x in np.arange(0.5 * D, width, D):
        for z in np.arange(0.5 * D, width, D):
            h = h0 + slope * x
            ys = np.arange(0.5 * D, h - 0.5 * D + 1e-9, D)
            cols.append(np.stack([np.full_like(ys, x), ys, np.full_like(ys, z)], -1))
            tops[(round(x / D - 0.5), round(z / D - 0.5))] = ys[-1] + R
    return np.concatenate(cols), tops


def test_heights_of_a_tilted_surface():
    """Each column's height is the top of its highest particle (centre + r), exactly."""
    x, tops = _tilted()
    cols = Columns.over([0, 0, 0], [0.4, 1, 0.4], D)
    h = height_field(x, R, cols)
    assert h.shape == (20, 20)
    want = np.array([[tops[(i, k)] for k in range(20)] for i in range(20)])
    np.testing.assert_allclose(h, want, atol=1e-9)


def test_empty_columns_read_the_level_set():
    """A column without particles takes the top of the grid level set's liquid (a plane
    y = 0.3 - 0.2 x, sampled on cells of 4 diameters) within a hundredth of a cell; without a
    level set it reads as the floor."""
    dx = 4 * D
    n = (6, 12, 6)
    origin = np.full(3, 0.5 * dx)
    c = origin + dx * np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1)
    phi = (c[..., 1] - (0.3 - 0.2 * c[..., 0])) / np.sqrt(1 + 0.04)
    ls = GridLevelSet(phi=phi.astype(np.float32), origin=origin, dx=dx)
    cols = Columns.over([0, 0, 0], [0.48, 0.96, 0.48], D)
    # particles only in the left half of the columns
    x = _lattice([0, 0, 0], [0.24, 0.2, 0.48])
    h = height_field(x, R, cols, ls)
    right = cols.centres()[..., 0] > 0.24
    want = 0.3 - 0.2 * cols.centres()[..., 0]
    np.testing.assert_allclose(h[right], want[right], atol=0.01 * dx)
    np.testing.assert_allclose(h[~right], 0.2, atol=1e-9)
    assert np.all(height_field(x, R, cols)[right] == 0.0)


class _Seq:
    """The parts of a Sequence the RMS reads: fps, radius, times and frames."""

    def __init__(self, frames, fps=10.0):
        self.frames, self.fps, self.particle_radius = frames, fps, R

    def times(self):
        return np.array([f.time for f in self.frames])

    def __getitem__(self, i):
        return self.frames[i]

    def __iter__(self):
        return iter(self.frames)


class _Frame:
    def __init__(self, time, position, kind=None):
        self.time, self.steps = time, {}
        self.attributes = {"position": position.astype(np.float32)}
        if kind is not None:
            self.attributes["kind"] = kind

    @property
    def position(self):
        return self.attributes["position"]

    def __contains__(self, name):
        return name in self.attributes

    def __getitem__(self, name):
        return self.attributes[name]


def test_rms_of_two_runs_in_diameters():
    """Two runs whose surfaces differ by half a diameter in one half of the columns and agree
    in the other: RMS = 0.5 / sqrt(2) diameters, matched on the frames they share (the
    second run lacks frame 2 and has a frame at a time the first lacks)."""
    flat = _lattice([0, 0, 0], [0.4, 0.2, 0.4])
    raised = flat.copy()
    raised[flat[:, 0] < 0.2, 1] += R  # half a diameter up
    a = _Seq([_Frame(t, flat) for t in (0.0, 0.1, 0.2)])
    b = _Seq([_Frame(0.0, raised), _Frame(0.1, raised), _Frame(0.15, flat)])
    diff = surface_rms(a, b, Columns.over([0, 0, 0], [0.4, 1, 0.4], 2 * D))
    assert diff.rms == pytest.approx(0.5 / np.sqrt(2), rel=1e-5)
    np.testing.assert_allclose(diff.times, [0.0, 0.1])
    assert surface_rms(a, a, Columns.over([0, 0, 0], [0.4, 1, 0.4], 2 * D)).rms == 0.0


def test_fictitious_particles_are_not_liquid():
    """liquid_positions drops the fictitious particles of a frame written with kinds."""
    x = _lattice([0, 0, 0], [0.1, 0.1, 0.1])
    kind = np.full(len(x), int(ParticleKind.BAND), np.int32)
    kind[:10] = int(ParticleKind.FICTITIOUS)
    assert len(liquid_positions(_Frame(0.0, x, kind))) == len(x) - 10


def test_crown_leaves_out_a_detached_droplet():
    """A pool (rest level 0.2), a jet on it up to 0.3 and a droplet at 0.4 three diameters above
    the jet: the connected crown is the jet's top above the rest level, the highest includes
    the droplet."""
    pool = _lattice([0, 0, 0], [0.4, 0.2, 0.4])
    jet = _lattice([0.18, 0.2, 0.18], [0.22, 0.3, 0.22])
    drop = np.array([[0.2, 0.3 + 3 * D, 0.2]])
    c = crown_height(np.concatenate([pool, jet, drop]), R, 0.2)
    assert c.connected == pytest.approx(jet[:, 1].max() + R - 0.2, abs=1e-9)
    assert c.highest == pytest.approx(drop[0, 1] + R - 0.2, abs=1e-9)
    # with the droplet touching the jet (one diameter above its top) it is part of the crown
    near = np.array([[0.2, jet[:, 1].max() + D, 0.2]])
    assert crown_height(np.concatenate([pool, jet, near]), R, 0.2).connected == pytest.approx(
        near[0, 1] + R - 0.2, abs=1e-9)


def test_surge_front_of_connected_liquid():
    """A collapsed column: a wedge thinning from 0.2 high at the back to one layer at x = 0.5,
    a droplet 4 diameters ahead: the front is the wedge's tip edge (last centre + r)."""
    x, _ = _tilted(slope=-0.4, h0=0.2 + D, width=0.5)
    x = x[x[:, 2] < 0.1]
    tip = x[:, 0].max() + R
    drop = np.array([[tip + 4 * D, 0.5 * D, 0.05]])
    assert surge_front(np.concatenate([x, drop]), R) == pytest.approx(tip, abs=1e-9)
    # above 0.1 only the part of the wedge higher than it counts
    high = x[x[:, 1] > 0.1]
    assert surge_front(x, R, above=0.1) == pytest.approx(high[:, 0].max() + R, abs=1e-9)


def _tongue(toe_height: float) -> np.ndarray:
    """A pool 10 diameters deep, a column 6 diameters wide and 20 high at its back, and one
    layer of toe 6 diameters long ahead of the column's foot with its centres at
    ``toe_height``, all 2 diameters thick."""
    pool = _lattice([0, 0, 0], [0.6, 10 * D, 2 * D])
    column = _lattice([0, 10 * D, 0], [6 * D, 20 * D, 2 * D])
    toe = _lattice([6 * D, 0, 0], [12 * D, D, 2 * D]) + [0, toe_height - R, 0]
    return np.concatenate([pool, column, toe])


def test_mean_front_moves_continuously_with_a_toe_at_its_height():
    """A thin toe lying at the height the front is read above: lifted from a twentieth of a
    diameter below to a twentieth above, the front above that one height jumps by the toe's
    length (6 diameters); averaged over heights half a diameter either side it moves by at
    most a fifth of that, and a toe well below all the heights leaves it at the column."""
    level = 10 * D + D
    low, high = _tongue(level - 0.05 * D), _tongue(level + 0.05 * D)
    assert surge_front(high, R, above=level) - surge_front(low, R, above=level) == pytest.approx(6 * D, abs=1e-9)
    band = (level - 0.5 * D, level + 0.5 * D)
    step = mean_front(high, R, band) - mean_front(low, R, band)
    assert 0.0 < step <= 0.2 * 6 * D
    assert mean_front(_tongue(level - D), R, band) == pytest.approx(6 * D, abs=1e-9)


def test_pieces_around_bends():
    """A U (two bars joined at the bottom, apart at the top) is one piece and a bar beside it
    another, whatever the voxels' order: the labels follow connections around the bend."""
    left = _lattice([0, 0, 0], [0.04, 0.3, 0.04])
    right = left + [0.2, 0, 0]
    bottom = _lattice([0.04, 0, 0], [0.2, 0.04, 0.04])
    apart = _lattice([0.3, 0.1, 0], [0.34, 0.4, 0.04])
    x = np.concatenate([right, bottom, left, apart])  # the U's highest-index voxels first
    labels = component_labels(x, R)
    u = len(x) - len(apart)
    assert len(np.unique(labels[:u])) == 1
    assert len(np.unique(labels[u:])) == 1 and labels[u] != labels[0]
    assert largest_piece(x, R).sum() == u


def test_connected_mask_needs_contact():
    """Two blocks one voxel apart are separate; blocks in contact (one diameter apart) join."""
    a = _lattice([0, 0, 0], [0.1, 0.1, 0.1])
    b = a + [0.1 + 2 * D, 0, 0]
    c = a + [0.1, 0, 0]
    seed = np.r_[np.ones(len(a), bool), np.zeros(len(a), bool)]
    assert connected_mask(np.concatenate([a, b]), R, seed).sum() == len(a)
    assert connected_mask(np.concatenate([a, c]), R, seed).all()


def test_volume_of_particles_and_grid():
    """A block 0.4 x 0.4 x 0.4: as particles its volume is N d^3 exactly; as the top 0.08 in
    particles over a level set holding the whole block, counted below the band's 0.08 depth,
    the volume is the block's within 1 %, and particles over the grid's liquid are not
    counted twice (band depth 0)."""
    whole = _lattice([0, 0, 0], [0.4, 0.4, 0.4])
    assert liquid_volume(whole, R) == pytest.approx(0.4**3, rel=1e-9)
    dx = 4 * D
    n = (5, 8, 5)
    origin = np.full(3, 0.5 * dx)
    c = origin + dx * np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1)
    phi = (c[..., 1] - 0.4).astype(np.float32)  # the walls bound the block at the grid's sides
    ls = GridLevelSet(phi=phi, origin=origin, dx=dx)
    band = _lattice([0, 0.32, 0], [0.4, 0.4, 0.4])
    assert liquid_volume(band, R, ls, band_depth=0.08) == pytest.approx(0.4**3, rel=0.01)
    assert liquid_volume(band, R, ls, band_depth=0.0) == pytest.approx(0.4**3, rel=0.01)


def _slab(lattice_top: float, d: float, nx: int = 12, layers: int = 4) -> np.ndarray:
    """``layers`` lattice layers (spacing d) under ``lattice_top`` over nx x nx columns."""
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(layers), np.arange(nx), indexing="ij")
    return np.stack([(ix + 0.5) * d, lattice_top - (iy + 0.5) * d, (iz + 0.5) * d], -1).reshape(-1, 3)


def _deep_grid(top: float, nx: int, d: float) -> GridLevelSet:
    """A coarse level set (cells of 2 d) of liquid a quarter diameter above ``top``."""
    dx = 2 * d
    n = (nx // 2, 10, nx // 2)
    c = (np.indices(n).transpose(1, 2, 3, 0) + 0.5) * dx
    return GridLevelSet(phi=(c[..., 1] - top - 0.25 * d).astype(np.float32), origin=np.full(3, 0.5 * dx), dx=dx)


def test_band_cover_finds_a_hole_down_to_the_grid():
    """A band of 4 layers over grid liquid: no holes and the deepest particle 4 d under the
    surface (3.5 d + half a voxel); a 3 x 3 column of the band removed down to the grid is
    found (every one of its voxels within W - d of the surface: 3 x 3 x 3), and no particle is
    deeper than before."""
    r, d = 0.01, 0.02
    top = 0.3
    band = _slab(top, d)
    grid = _deep_grid(top, 12, d)
    lo, hi = np.zeros(3), np.array([12 * d, 0.4, 12 * d])
    whole = band_cover(band, r, 4 * d, lo, hi, grid)
    assert whole.holes == 0 and whole.near == 12 * 12 * 3
    assert whole.deepest == pytest.approx(3.5 * d, abs=1e-9)
    cols = (band[:, 0] > 4 * d) & (band[:, 0] < 7 * d) & (band[:, 2] > 4 * d) & (band[:, 2] < 7 * d)
    holed = band_cover(band[~cols], r, 4 * d, lo, hi, grid)
    assert holed.holes == 1 * 1 * 3  # only the middle column has no filled face neighbour
    wide = (band[:, 0] > 3 * d) & (band[:, 0] < 8 * d) & (band[:, 2] > 3 * d) & (band[:, 2] < 8 * d)
    assert band_cover(band[~wide], r, 4 * d, lo, hi, grid).holes == 3 * 3 * 3
    assert holed.deepest == pytest.approx(whole.deepest, abs=1e-9)
