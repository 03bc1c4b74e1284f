"""The particle set of a FLIP solver: double-buffered (the cell sort and the reseeder's
compaction write the back buffers, which then become the front: no copy back, no
allocation), with APIC's affine matrices ``c``."""

from __future__ import annotations

import warp as wp

from embrun.particles import ParticleSet


def flip_particles(capacity: int, device: str, apic: bool, radius: float) -> ParticleSet:
    """Room for ``capacity`` particles. ``c`` (row a = grad of velocity component a) is carried
    only with APIC: the other transfers never write it, so it stays zero, unsorted."""
    ps = ParticleSet(capacity, device, radius=radius, double_buffered=True)
    ps.register("c", wp.mat33, carried=apic)
    return ps


def bytes_per_particle(apic: bool) -> int:
    """Device bytes per particle slot: the particle set (two buffers of each carried array),
    the cell grid's sort keys and values (two int32 each, twice), its scratch arrays from the
    set-up reorder (x, v, c, id) and the reseeder's keep and keep_scan."""
    return flip_particles(0, "cpu", apic, 0.0).slot_bytes() + 4 * 4 + (12 + 12 + 36 + 4) + 8
