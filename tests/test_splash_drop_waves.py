"""A single droplet falling onto a flat pool, through the whole splash post-process: its fine
particles re-enter the pool and raise a ring wave whose radius grows at the set wave speed
(within 5 %), whose energy decays at the set damping (within 10 %), and ahead of which the
pool stays flat (issue 17's acceptance).

The input is synthetic: a pool at rest (a lattice of spacing 2 r) and one particle falling
from rest on the exact parabola above its centre, resting on the surface once it lands.
"""

from __future__ import annotations

import numpy as np
import pytest

from embrun.io.sequence import Frame, read_sequence
from embrun.io.sequence_writer import SequenceMeta, SequenceWriter
from embrun.splash import SplashParams, upsample
from embrun.splash.wave_coupling import WaveParams

R = 0.02
FPS = 30.0
G = np.array([0.0, -9.81, 0.0])
SIDE = 0.8
TOP = 0.08                      # the pool's surface (two layers of particles)
SPEED, DAMPING = 0.5, 3.0       # the set wave speed (m/s) and damping (1/s)
FRAMES = 30


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    root = tmp_path_factory.mktemp("drop")
    k = np.arange(R, SIDE, 2 * R)
    pool = np.stack(np.meshgrid(k, np.arange(R, TOP, 2 * R), k, indexing="ij"), -1).reshape(-1, 3)
    centre = np.array([SIDE / 2, 0.35, SIDE / 2])
    meta = SequenceMeta(scene={"name": "drop", "gravity": list(G)}, solver="synthetic", fps=FPS,
                        particle_radius=R, domain={"min": [0.0] * 3, "max": [SIDE, 0.6, SIDE]}, up_axis="y",
                        attributes=["position", "velocity", "id"])
    writer = SequenceWriter.create(root / "in", meta)
    for i in range(FRAMES):
        t = i / FPS
        x, v = centre + 0.5 * G * t * t, G * t
        if x[1] < TOP + R:
            x, v = np.array([centre[0], TOP + R, centre[2]]), np.zeros(3)
        attrs = {"position": np.vstack([pool, x]).astype(np.float32),
                 "velocity": np.vstack([np.zeros_like(pool), v]).astype(np.float32),
                 "id": np.arange(len(pool) + 1, dtype=np.int32)}
        writer.write_frame(Frame(index=i, time=t, attributes=attrs, steps={}))
    params = SplashParams(waves=WaveParams(wave_speed=SPEED, damping=DAMPING))
    upsample(writer.sequence(), root / "out", params)
    return read_sequence(root / "out")


def _rings(out):
    """Per frame after the last re-entry: time, ring radius (maximum of the azimuthally
    averaged |h| about the re-entries' centre), energy, and (|h| ahead of r, peak |h|)."""
    hits = [(f.time, f.steps["splash_reentry_position"]) for f in out if len(f.steps["splash_reentry_position"])]
    assert hits, "the droplet's fine particles never re-entered"
    centre = np.concatenate([p for _, p in hits])[:, [0, 2]].mean(0)
    first, last = hits[0][0], hits[-1][0]
    rows = []
    for f in out:
        if f.time <= last:
            continue
        lo_a, lo_b, cell = f.steps["splash_wave_grid"]
        h = np.abs(f.steps["splash_wave_height"].astype(np.float64))
        xs = lo_a + (np.arange(h.shape[0]) + 0.5) * cell
        zs = lo_b + (np.arange(h.shape[1]) + 0.5) * cell
        r = np.hypot(xs[:, None] - centre[0], zs[None, :] - centre[1])
        b = (r / (0.5 * cell)).astype(np.int64)
        prof = np.bincount(b.ravel(), h.ravel()) / np.maximum(np.bincount(b.ravel()), 1)
        rows.append((f.time, (np.argmax(prof) + 0.5) * 0.5 * cell, float(f.steps["splash_wave_energy"][0]), r, h))
    return first, cell, rows


def test_ring_grows_at_the_set_speed_and_the_pool_ahead_stays_flat(out):
    """From the re-entries on, the ring's radius grows at the set wave speed within 5 %
    (least-squares slope while it runs from 0.06 m to 0.3 m, before the walls at 0.4 m);
    farther than c (t - first re-entry) + the source radius (3 cells) + the parent's radius
    + 5 cells, |h| stays below 1e-3 of the peak."""
    first, cell, rows = _rings(out)
    t = np.array([row[0] for row in rows])
    radius = np.array([row[1] for row in rows])
    run = (radius > 0.06) & (radius < 0.3)
    assert run.sum() >= 8
    assert np.polyfit(t[run], radius[run], 1)[0] == pytest.approx(SPEED, rel=0.05)
    for time, _, _, r, h in rows:
        ahead = r > SPEED * (time - first) + 3 * cell + R + 5 * cell
        if SPEED * (time - first) < 0.3:
            assert ahead.any() and h[ahead].max() <= 1e-3 * h.max()


def test_ring_energy_decays_at_the_set_damping(out):
    """After the last re-entry the wave energy decays as exp(-gamma t) (the damped wave
    equation: dE/dt = -gamma x twice the kinetic energy, half the total on average): the
    fitted rate of log E is the set damping within 10 %."""
    _, _, rows = _rings(out)
    t = np.array([row[0] for row in rows])
    energy = np.array([row[2] for row in rows])
    assert np.all(energy > 0)
    rate = -np.polyfit(t, np.log(energy), 1)[0]
    assert rate == pytest.approx(DAMPING, rel=0.10)


def test_calm_cells_are_those_the_slow_bulk_covers():
    """A lattice of bulk particles (spacing 2 r) over part of the domain covers every wave cell
    under it, however fine the cells (no gaps), and none beyond half a spacing from it; cells
    that a particle faster than ``quiet_speed`` covers are not calm, those only slow ones cover
    are."""
    from embrun.splash.wave_coupling import WaveCoupling

    domain = {"min": [0.0] * 3, "max": [SIDE, 0.6, SIDE]}
    coupling = WaveCoupling(WaveParams(), domain, 1, 0.005, "cpu", R)
    k = np.arange(R, SIDE / 2, 2 * R)                    # the pool covers x, z < SIDE / 2
    xz = np.stack(np.meshgrid(k, k, indexing="ij"), -1).reshape(-1, 2)
    x = np.column_stack([xz[:, 0], np.full(len(xz), TOP), xz[:, 1]])
    v = np.zeros_like(x)
    fast = xz[:, 0] > SIDE / 4                             # the half at larger x moves fast
    v[fast, 0] = 2.0 * coupling.params.quiet_speed
    xs, zs = coupling.waves.cell_centres()
    under = (xs[:, None] < SIDE / 2) & (zs[None, :] < SIDE / 2)
    assert coupling.waves.cell < R
    assert np.all(coupling.calm(x, np.zeros_like(x)) == under)
    calm = coupling.calm(x, v)
    slow_only = under & (xs[:, None] < SIDE / 4 - R)
    assert np.all(calm[slow_only]) and not np.any(calm[under & (xs[:, None] > SIDE / 4 + R)])
    assert not np.any(calm[~under])
