"""The one particle container of the particle solvers (SPH, FLIP) and of the frames.

A :class:`ParticleSet` holds ``n`` of ``capacity`` particles on one Warp device:

- positions ``x`` and velocities ``v`` (vec3), a persistent int32 ``id`` (never reused:
  :attr:`ParticleSet.next_id` is the next one to give out),
- per-particle ``mass`` where masses differ (else :attr:`ParticleSet.uniform_mass`), per-particle
  ``kind`` (a :class:`ParticleKind`) where kinds differ (else :attr:`ParticleSet.uniform_kind`),
  and the particle ``radius``,
- named extra attributes that a solver registers (DFSPH's stiffness ``kappa``, APIC's affine
  matrices ``c``), each with a dtype and whether it is *carried*: carried attributes follow
  the particles when they are sorted or compacted and are checkpointed; the others are
  per-particle scratch (sized to the capacity, contents not kept in order).

Every attribute is an attribute of the set of the same name (``ps.x``, ``ps.kappa``).

Sorting (:meth:`ParticleSet.reorder` by a cell grid, :meth:`ParticleSet.permute`,
:meth:`ParticleSet.sort_by_key`) and compaction (:meth:`ParticleSet.compact`) move every carried
attribute and the id together. A set is single-buffered (a sort gathers into a scratch array and
copies back: the arrays never move) or, with ``double_buffered=True``, keeps a back buffer of
every carried attribute: a sort or compaction then writes the back buffers and swaps them to the
front (no copy back, no allocation; FLIP's way).

The flat float views ``xf`` and ``vf`` (x and v as 3n floats, for the vectorised neighbour-list
loops) alias the current front ``x`` and ``v``. Invariant: in a single-buffered set x and v are
never reallocated but by :meth:`ParticleSet.reserve`, so a kernel argument list may hold
``xf``/``vf`` (or ``x``/``v``, or a registered array) until the next ``reserve``; in a
double-buffered set every :meth:`ParticleSet.swap` (and so every sort and compaction) changes the
front arrays and their views: read ``ps.x``, ``ps.xf``, ... again after it.

One checkpoint format: :meth:`ParticleSet.checkpoint` gives host copies of the carried attributes
(internal order, so a resume is bitwise) and ``next_id`` under an optional key prefix (a solver
holding two sets gives each its own); :meth:`ParticleSet.restore` reads them back and refuses a
missing field or a wrong particle count with a :class:`SolverError` naming it.
:meth:`ParticleSet.frame_attributes` gives the id-ordered host arrays a frame is written from.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.neighbors import CellGrid, gather
from embrun.solver import SolverError


class ParticleKind(IntEnum):
    """What a particle is, written to frames as ``kind`` (the values are stable on disk)."""

    FLUID = 0
    FICTITIOUS = 1
    SPLASH = 2
    BAND = 3
    BOUNDARY = 4


@wp.kernel
def _compact(
    start: int,
    keep: wp.array(dtype=wp.int32),
    keep_scan: wp.array(dtype=wp.int32),
    src: wp.array(dtype=Any),
    dst: wp.array(dtype=Any),
):
    # each kept particle writes its own slot (the exclusive scan of keep): a conflict-free scatter
    i = wp.tid() + start
    if keep[i] != 0:
        dst[keep_scan[i]] = src[i]


_COMPACTS: dict[Any, Any] = {}


def _compact_of(dtype: Any) -> Any:
    """The concrete ``_compact`` of one dtype (packed directly at launch, as the gathers)."""
    k = _COMPACTS.get(dtype)
    if k is None:
        arr = wp.array(dtype=dtype)
        k = _COMPACTS[dtype] = wp.overload(_compact, {"start": int, "keep": wp.array(dtype=wp.int32),
                                                      "keep_scan": wp.array(dtype=wp.int32), "src": arr, "dst": arr})
    return k


# the dtypes of the built-in solvers' attributes: their overloads exist before the module is
# first compiled, so no later launch recompiles it
for _dtype in (wp.vec3, wp.float32, wp.int32, wp.mat33):
    _compact_of(_dtype)

#: names the set itself defines (x, v, id, mass, kind are registered by the set)
_BUILT_IN = ("x", "v", "id", "mass", "kind")


def _warp_dtype(dtype: Any) -> Any:
    return {float: wp.float32, int: wp.int32}.get(dtype, dtype)


def _host_layout(dtype: Any) -> tuple[Any, tuple[int, ...]]:
    """NumPy scalar type and per-particle shape of one Warp dtype (vec3: float32, (3,))."""
    shape = tuple(getattr(dtype, "_shape_", ()))
    scalar = getattr(dtype, "_wp_scalar_type_", dtype)
    return np.dtype(wp.dtype_to_numpy(scalar)), shape


@dataclass
class Attribute:
    """One per-particle array of a set (and its back buffer, where it has one)."""

    name: str
    dtype: Any
    carried: bool
    front: wp.array
    back: wp.array | None = None


class ParticleSet:
    """``n`` of ``capacity`` particles on ``device`` (see the module notes).

    ``mass``: the particles' uniform mass (kg), the fill of the per-particle masses where
    ``per_particle_mass``; None where the method has no particle mass (FLIP). ``kind``: the
    particles' kind, the fill of the per-particle kinds where ``per_particle_kind``.
    """

    def __init__(
        self,
        capacity: int,
        device: str,
        *,
        radius: float,
        mass: float | None = None,
        per_particle_mass: bool = False,
        kind: ParticleKind = ParticleKind.FLUID,
        per_particle_kind: bool = False,
        double_buffered: bool = False,
    ) -> None:
        self.capacity = int(capacity)
        self.device = device
        self.radius = float(radius)
        self.uniform_mass = None if mass is None else float(mass)
        self.uniform_kind = ParticleKind(kind)
        self.double_buffered = bool(double_buffered)
        #: particles in use (slots 0..n-1)
        self.n = 0
        #: the id the next new particle gets
        self.next_id = 0
        self.attributes: dict[str, Attribute] = {}
        self._views: dict[int, wp.array] = {}
        self._scratch: dict[tuple[Any, int], wp.array] = {}
        self.mass: wp.array | None = None
        self.kind: wp.array | None = None
        self._add("x", wp.vec3, True)
        self._add("v", wp.vec3, True)
        if per_particle_mass:
            if mass is None:
                raise ValueError("per-particle masses need the uniform mass they start from")
            self._add("mass", wp.float32, True)
        if per_particle_kind:
            self._add("kind", wp.int32, True)
        self._add("id", wp.int32, True)

    # -- attributes ----------------------------------------------------------------
    def _add(self, name: str, dtype: Any, carried: bool) -> wp.array:
        dtype = _warp_dtype(dtype)
        back = None
        if carried and self.double_buffered:
            back = wp.zeros(self.capacity, dtype=dtype, device=self.device)
        attr = Attribute(name, dtype, carried, wp.zeros(self.capacity, dtype=dtype, device=self.device), back)
        self.attributes[name] = attr
        self._refresh()
        return attr.front

    def register(self, name: str, dtype: Any, carried: bool = True) -> wp.array:
        """Add a per-particle attribute ``name`` (zeros; ``dtype`` a Warp dtype, ``float`` for
        float32) and return its array, also ``ps.<name>``. ``carried``: it moves with the
        particles when they are sorted or compacted and is checkpointed (else: scratch). In a
        double-buffered set a carried attribute's array changes at every swap: read
        ``ps.<name>`` after sorts and compactions, do not keep the returned array."""
        if not name.isidentifier() or name.startswith("_") or name in _BUILT_IN or hasattr(self, name):
            raise ValueError(f"'{name}' cannot name a particle attribute (taken, or not an identifier)")
        return self._add(name, dtype, carried)

    def carried(self) -> list[str]:
        """Names of the carried attributes, in the order they are sorted and checkpointed."""
        return [a.name for a in self.attributes.values() if a.carried]

    def back(self, name: str) -> wp.array:
        """The back buffer of a carried attribute of a double-buffered set."""
        back = self.attributes[name].back
        if back is None:
            raise ValueError(f"particle attribute '{name}' has no back buffer")
        return back

    def _refresh(self) -> None:
        """Point the attribute names and the flat views at the front arrays."""
        for a in self.attributes.values():
            setattr(self, a.name, a.front)
        self.xf = self._flat(self.attributes["x"].front)
        if "v" in self.attributes:
            self.vf = self._flat(self.attributes["v"].front)

    def _flat(self, a: wp.array) -> wp.array:
        view = self._views.get(id(a))
        if view is None:
            view = self._views[id(a)] = a.view(float).flatten()
        return view

    def slot_bytes(self) -> int:
        """Device bytes per particle slot of the set's arrays (back buffers included)."""
        total = 0
        for a in self.attributes.values():
            total += wp.types.type_size_in_bytes(a.dtype) * (1 if a.back is None else 2)
        return total

    # -- order ---------------------------------------------------------------------
    def _movable(self) -> tuple[list[wp.array], list[wp.array] | None]:
        attrs = [a for a in self.attributes.values() if a.carried]
        return [a.front for a in attrs], [a.back for a in attrs] if self.double_buffered else None

    def swap(self, n: int | None = None) -> None:
        """Make the back buffers (filled with ``n`` particles; default: as many as now) the
        front ones. Changes ``x``, ``v``, ``xf``, ``vf`` and every carried array."""
        if not self.double_buffered:
            raise ValueError("swap needs a double-buffered particle set")
        for a in self.attributes.values():
            if a.back is not None:
                a.front, a.back = a.back, a.front
        if n is not None:
            self.n = int(n)
        self._refresh()

    def reorder(self, cells: CellGrid) -> None:
        """Sort the particles into the order of ``cells`` (built on ``x`` and ``n`` before):
        its reorder kernel permutes every carried attribute (in place, or into the back
        buffers, which then become the front)."""
        fronts, backs = self._movable()
        cells.reorder(*fronts, into=backs)
        if backs is not None:
            self.swap()

    def permute(self, order: wp.array | np.ndarray) -> None:
        """Slot k gets the particle now in slot ``order[k]`` (a permutation of 0..n-1)."""
        order = self._device_int(order, "order")
        fronts, backs = self._movable()
        gather(order, self.n, fronts, self.device, backs, self._scratch)
        if backs is not None:
            self.swap()

    def sort_by_key(self, keys: wp.array | np.ndarray) -> None:
        """Sort the particles stably by ``keys`` (int32 or float32, one per particle)."""
        host = keys.numpy() if isinstance(keys, wp.array) else np.asarray(keys)
        self.permute(np.argsort(host[: self.n], kind="stable").astype(np.int32))

    def compact(self, keep: wp.array | np.ndarray, keep_scan: wp.array | None = None,
                n_keep: int | None = None) -> int:
        """Keep the particles with ``keep[i] != 0`` (int32 or bool, one per particle), in their
        order, and return how many. ``keep_scan`` (the exclusive prefix sum of keep) and
        ``n_keep`` where the caller has them (FLIP's reseeder), else computed here."""
        keep = self._device_int(keep, "keep")
        n = self.n
        if keep_scan is None:
            keep_scan = wp.empty(max(n, 1), dtype=wp.int32, device=self.device)
            wp.utils.array_scan(keep[:n], keep_scan[:n], inclusive=False)
        if n_keep is None:
            n_keep = int(keep_scan.numpy()[n - 1] + keep.numpy()[n - 1]) if n > 0 else 0
        fronts, backs = self._movable()
        if backs is not None:
            for a, out in zip(fronts, backs, strict=True):
                launch(_compact_of(a.dtype), n, [keep, keep_scan, a, out], self.device, gather=True)
            self.swap(n_keep)
            return n_keep
        for a in fronts:
            key = (a.dtype, a.shape[0])
            tmp = self._scratch.get(key)
            if tmp is None:
                tmp = self._scratch[key] = wp.empty_like(a)
            launch(_compact_of(a.dtype), n, [keep, keep_scan, a, tmp], self.device, gather=True)
            wp.copy(a, tmp, count=n_keep)
        self.n = int(n_keep)
        return self.n

    def _device_int(self, a: wp.array | np.ndarray, what: str) -> wp.array:
        if isinstance(a, wp.array):
            return a
        host = np.asarray(a)
        if host.shape[0] < self.n:
            raise ValueError(f"'{what}' has {host.shape[0]} entries for {self.n} particles")
        return wp.array(host.astype(np.int32), dtype=wp.int32, device=self.device)

    # -- size ----------------------------------------------------------------------
    def reserve(self, capacity: int) -> None:
        """Grow to at least ``capacity`` slots, keeping the particles. Reallocates every array:
        x, v, xf, vf and the registered arrays must be read from the set again."""
        capacity = int(capacity)
        if capacity <= self.capacity:
            return
        for a in self.attributes.values():
            grown = wp.zeros(capacity, dtype=a.dtype, device=self.device)
            wp.copy(grown, a.front, count=self.n)
            a.front = grown
            if a.back is not None:
                a.back = wp.zeros(capacity, dtype=a.dtype, device=self.device)
        self.capacity = capacity
        self._views.clear()
        self._scratch.clear()
        self._refresh()

    def _fill(self, name: str, values: Any | None, n: int) -> np.ndarray:
        """Host array of ``capacity`` rows for attribute ``name``: ``values`` in the first n
        rows (the uniform mass or kind, or zeros, where None), zeros after them."""
        attr = self.attributes[name]
        scalar, shape = _host_layout(attr.dtype)
        host = np.zeros((self.capacity, *shape), dtype=scalar)
        if values is None:
            if name == "mass":
                values = self.uniform_mass
            elif name == "kind":
                values = int(self.uniform_kind)
        if values is not None:
            host[:n] = np.asarray(values, dtype=scalar)
        return host

    def load(self, x: np.ndarray, v: np.ndarray, ids: np.ndarray | None = None, **values: np.ndarray) -> None:
        """Replace the particles by ``x`` and ``v`` (n x 3), with ``ids`` (default 0..n-1;
        next_id then moves past the largest) and values of other attributes by name (mass and
        kind default to the uniform ones, the rest to zeros). The slots after n are zeroed."""
        n = len(x)
        if n > self.capacity:
            raise SolverError(f"{n} particles exceed the particle set's capacity {self.capacity}")
        for name in values:
            if name not in self.attributes or name in ("x", "v", "id"):
                raise ValueError(f"load: no particle attribute '{name}' to set")
        given = {"x": x, "v": v, "id": np.arange(n) if ids is None else ids, **values}
        for name, attr in self.attributes.items():
            if attr.carried or name in given:
                attr.front.assign(self._fill(name, given.get(name), n))
        self.n = n
        if n > 0:
            self.next_id = max(self.next_id, int(np.max(given["id"])) + 1)

    def append(self, x: np.ndarray, v: np.ndarray, **values: np.ndarray) -> np.ndarray:
        """Add particles after the current ones with new ids (returned); other attributes as in
        :meth:`load`. Refuses to go past the capacity (:meth:`reserve` first)."""
        k = len(x)
        n = self.n
        if n + k > self.capacity:
            raise SolverError(f"{n + k} particles exceed the particle set's capacity {self.capacity}")
        ids = np.arange(self.next_id, self.next_id + k, dtype=np.int32)
        given = {"x": x, "v": v, "id": ids, **values}
        for name, attr in self.attributes.items():
            if attr.carried or name in given:
                host = self._fill(name, given.get(name), k)[:k]
                if k > 0:
                    wp.copy(attr.front, wp.array(host, dtype=attr.dtype, device=self.device), dest_offset=n, count=k)
        self.n = n + k
        self.next_id += k
        return ids

    # -- host copies ---------------------------------------------------------------
    def host(self, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Host copies of the first n entries of ``names`` (default: the carried attributes),
        in internal order."""
        names = self.carried() if names is None else list(names)
        return {name: self.attributes[name].front.numpy()[: self.n].copy() for name in names}

    def id_order(self) -> np.ndarray:
        """The internal slots in id order (slot of the smallest id first)."""
        return np.argsort(self.attributes["id"].front.numpy()[: self.n], kind="stable")

    def frame_attributes(self, extras: Iterable[str] = (),
                         arrays: Mapping[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """The host arrays a frame needs, one row per particle, ordered by id: position,
        velocity, id, mass (where the set has a mass), kind, the registered attributes named in
        ``extras``, and ``arrays`` (further per-particle host arrays in internal order, e.g.
        the density a solver holds elsewhere) reordered the same way."""
        n, order = self.n, self.id_order()
        h = self.host(["x", "v", "id", *extras])
        out = {
            "position": h.pop("x")[order].astype(np.float32),
            "velocity": h.pop("v")[order].astype(np.float32),
            "id": h.pop("id")[order].astype(np.int32),
        }
        if self.mass is not None:
            out["mass"] = self.mass.numpy()[:n][order].astype(np.float32)
        elif self.uniform_mass is not None:
            out["mass"] = np.full(n, self.uniform_mass, dtype=np.float32)
        if self.kind is not None:
            out["kind"] = self.kind.numpy()[:n][order].astype(np.int32)
        else:
            out["kind"] = np.full(n, int(self.uniform_kind), dtype=np.int32)
        for name, a in h.items():
            out[name] = a[order]
        for name, a in (arrays or {}).items():
            out[name] = np.asarray(a)[:n][order]
        return out

    # -- checkpoints ---------------------------------------------------------------
    def checkpoint(self, prefix: str = "") -> dict[str, np.ndarray]:
        """The carried attributes (internal order) and next_id, each under ``prefix + name``."""
        data = {prefix + name: a for name, a in self.host().items()}
        data[prefix + "next_id"] = np.array([self.next_id], dtype=np.int64)
        return data

    def restore(self, data: Mapping[str, np.ndarray], prefix: str = "", count: int | None = None) -> None:
        """Load a state written by :meth:`checkpoint` (with the same ``prefix``). ``count``: the
        particle count the owner requires (a fixed set), else any count up to the capacity."""
        for name in [*self.carried(), "next_id"]:
            if prefix + name not in data:
                raise SolverError(f"checkpoint lacks '{prefix}{name}', a particle attribute of this solver")
        x = prefix + "x"
        n = int(np.shape(data[x])[0])
        if count is not None and n != count:
            raise SolverError(f"checkpoint '{x}' holds {n} particles, the scene has {count}")
        if n > self.capacity:
            raise SolverError(f"checkpoint '{x}' holds {n} particles, more than the capacity {self.capacity}")
        host = {}
        for name in self.carried():
            key = prefix + name
            scalar, shape = _host_layout(self.attributes[name].dtype)
            src = np.asarray(data[key])
            if src.shape != (n, *shape):
                raise SolverError(f"checkpoint '{key}' has shape {src.shape}, expected {(n, *shape)} "
                                  f"(the {n} particles of '{x}')")
            host[name] = src.astype(scalar, copy=False)
        for name, values in host.items():
            self.attributes[name].front.assign(self._fill(name, values, n))
        self.n = n
        self.next_id = int(np.asarray(data[prefix + "next_id"]).reshape(-1)[0])
