"""Splash upsampling as a post-process: a Sequence in, a Sequence with fine splash particles out.

Per frame, in order (the process carries its state from frame to frame):

1. classify the input particles (:mod:`embrun.splash.classify`): splash or bulk;
2. fly the fine particles from the previous frame's time to this one
   (:mod:`embrun.splash.ballistic`);
3. re-entry: a fine particle inside the level set of this frame's liquid (every particle
   that is not splash), or whose parent is no longer splash (the parent is written again),
   is removed; its position and momentum (liquid density x its volume x its velocity) are
   recorded, and its impulse becomes a source of the surface waves
   (:mod:`embrun.splash.wave_coupling`), which step over the frame on the calm parts of the
   bulk;
   with ``follow`` (default), each remaining fine particle whose parent was splash in the
   last frame then takes on its parent's deviation from free flight over the frame (the
   coarse simulation's forces on the parent: see ``_follow_parents``), a shift at the
   frame boundary; between frames every fine particle flies ballistically;
4. upsample the particles that became splash in this frame (:mod:`embrun.splash.upsample`),
   in the order of their ids (the fine ids do not depend on the input's order);
5. write the bulk particles (kind FLUID, the input's radius and ids) and the fine particles
   (kind SPLASH, their radius, ids from :data:`FINE_ID_BASE` up, never reused); the splash
   particles themselves are replaced by their fine particles.

The state after each frame (:meth:`SplashUpsampling.checkpoint`) goes to the output's
checkpoints, from which ``resume`` goes on bitwise as an uninterrupted run would.

The frame's step diagnostics gain ``splash_particles``, ``splash_fine``,
``splash_reentries``, ``splash_wave_energy`` (the wave field's energy, m^4/s^2; one value each),
``splash_reentry_position`` / ``splash_reentry_momentum`` ((k, 3) each), and with the waves
``splash_wave_height`` (the height field, (nx, nz) float32), ``splash_wave_active`` (its calm
cells, (nx, nz) uint8) and ``splash_wave_grid``
([lo_a, lo_b, cell] over the two horizontal axes in increasing order), from which the surface
meshes can be displaced.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from embrun.errors import SceneError, SequenceError
from embrun.io.sequence import Frame, Sequence
from embrun.io.sequence_writer import SequenceMeta
from embrun.particles import ParticleKind
from embrun.post.base import Progress, SequencePostProcess
from embrun.splash.ballistic import AirDrag, Solids, fly
from embrun.splash.classify import BulkField, Classifier, ClassifyParams, match_ids, take
from embrun.splash.surface_waves import up_index
from embrun.splash.upsample import fine_radius, neighbour_motion, particle_volume, spawn
from embrun.splash.wave_coupling import WaveCoupling, WaveParams

#: the first id of the fine particles (input ids must be below it)
FINE_ID_BASE = 1 << 40
#: the attributes of the output frames
OUTPUT_ATTRIBUTES = ["position", "velocity", "id", "kind", "radius"]


@dataclass
class SplashParams:
    factor: int = 16                # fine particles per splash particle
    seed: int = 0                   # of the fine particles' placement and jitter
    substeps: int = 8               # RK4 flight sub-steps per frame
    jitter: float = 2.0             # x the neighbours' unexplained velocity spread
    follow: bool = True             # fine particles follow their parent's deviation from free flight
    neighbourhood: float = 32.0     # widest support of the splash neighbours' velocity spread, x r
    classify: ClassifyParams = field(default_factory=ClassifyParams)
    drag: AirDrag = field(default_factory=AirDrag)
    waves: WaveParams = field(default_factory=WaveParams)

    def check(self) -> None:
        if isinstance(self.factor, bool) or not isinstance(self.factor, int) or self.factor < 2:
            raise SceneError(f"must be an integer >= 2, got {self.factor!r}", param="factor")
        if self.substeps < 1:
            raise SceneError(f"must be >= 1, got {self.substeps}", param="substeps")
        if not self.jitter >= 0:
            raise SceneError(f"must be >= 0, got {self.jitter}", param="jitter")
        if not self.neighbourhood >= 4:
            raise SceneError(f"must be >= 4 (particle radii), got {self.neighbourhood}", param="neighbourhood")
        c = self.classify
        for name in ("enter", "leave", "min_neighbours"):
            if getattr(c, name) < 1:
                raise SceneError(f"must be >= 1, got {getattr(c, name)}", param=name)
        if not c.tolerance > 0:
            raise SceneError(f"must be > 0, got {c.tolerance}", param="tolerance")
        for name in ("rho_air", "drag_coefficient", "rho_liquid"):
            if not getattr(self.drag, name) >= 0 or (name == "rho_liquid" and not self.drag.rho_liquid > 0):
                raise SceneError(f"must be >= 0 (rho_liquid > 0), got {getattr(self.drag, name)}", param=name)
        if not self.waves.quiet_speed > 0:
            raise SceneError(f"must be > 0, got {self.waves.quiet_speed}", param="quiet_speed")
        for name in ("wave_speed", "damping"):
            value = getattr(self.waves, name)
            if value is not None and not (value > 0 if name == "wave_speed" else value >= 0):
                raise SceneError(f"must be {'> 0' if name == 'wave_speed' else '>= 0'}, got {value}", param=name)
        if not self.waves.source_strength >= 0:
            raise SceneError(f"must be >= 0, got {self.waves.source_strength}", param="source_strength")


@dataclass
class FineParticles:
    """The fine particles in flight (double precision state)."""

    x: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    id: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    parent: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # the input id

    def keep(self, mask: np.ndarray) -> None:
        self.x, self.v, self.radius = self.x[mask], self.v[mask], self.radius[mask]
        self.id, self.parent = self.id[mask], self.parent[mask]

    def add(self, x: np.ndarray, v: np.ndarray, radius: float, ids: np.ndarray, parents: np.ndarray) -> None:
        self.x, self.v = np.concatenate([self.x, x]), np.concatenate([self.v, v])
        self.radius = np.concatenate([self.radius, np.full(len(x), radius)])
        self.id = np.concatenate([self.id, ids])
        self.parent = np.concatenate([self.parent, parents])


@dataclass
class ParentStates:
    """The splash particles of the last frame (input ids, positions, velocities)."""

    id: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    x: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def scene_gravity(scene: dict) -> np.ndarray:
    return np.asarray((scene or {}).get("gravity", (0.0, -9.81, 0.0)), dtype=np.float64)


class SplashUpsampling(SequencePostProcess):
    """The post-process (see the module's notes); ``INPUT/splash`` by default."""

    name = "splash"
    params_type = SplashParams
    stateful = True

    def __init__(self, params: SplashParams | None = None, device: str = "cpu") -> None:
        super().__init__(params)
        self.device = device

    def output_meta(self, meta: SequenceMeta) -> SequenceMeta:
        return replace(meta, attributes=list(OUTPUT_ATTRIBUTES))

    def prepare(self, seq: Sequence) -> None:
        missing = [i for i in range(len(seq)) if not seq.frame_path(i).is_file()]
        if missing:
            raise SequenceError(f"frame {missing[0]} '{seq.frame_path(missing[0])}' is missing")
        p = self.params
        self.radius = seq.particle_radius
        self.lo, self.hi = seq.meta["domain"]["min"], seq.meta["domain"]["max"]
        self.gravity = scene_gravity(seq.scene)
        self.solids = Solids(seq.scene, seq.meta["domain"], self.device)
        self.classifier = Classifier(p.classify, self.gravity, seq.fps)
        self.fine = FineParticles()
        self.next_fine = FINE_ID_BASE
        self.time: float | None = None
        self.parents = ParentStates()
        up = up_index(seq.meta)
        self.waves = (WaveCoupling(p.waves, seq.meta["domain"], up, fine_radius(self.radius, p.factor), self.device,
                                   self.radius)
                      if p.waves.enabled else None)

    def checkpoint(self) -> dict[str, np.ndarray]:
        """The state after the last frame: classifier history, fine particles, last splash
        parents, wave field, next fine id and time (``resume`` goes on from it bitwise)."""
        parts = {"classify": self.classifier.state(), "fine": vars(self.fine), "parents": vars(self.parents),
                 "waves": self.waves.waves.state() if self.waves is not None else {}}
        state = {f"{part}_{k}": np.asarray(a) for part, arrays in parts.items() for k, a in arrays.items()}
        state["next_fine"] = np.int64(self.next_fine)
        state["time"] = np.float64(np.nan if self.time is None else self.time)
        return state

    def restore(self, state: dict[str, np.ndarray]) -> None:
        def part(name: str) -> dict[str, np.ndarray]:
            return {k[len(name) + 1:]: v for k, v in state.items() if k.startswith(name + "_")}

        try:
            self.classifier.restore(part("classify"))
            self.fine = FineParticles(**part("fine"))
            self.parents = ParentStates(**part("parents"))
            if self.waves is not None:
                self.waves.waves.restore(part("waves"))
            self.next_fine = int(state["next_fine"])
            t = float(state["time"])
        except (KeyError, TypeError, SceneError) as e:
            raise SequenceError(f"a splash checkpoint lacks its state ({e}); run again without resuming",
                                param="resume") from None
        self.time = None if np.isnan(t) else t

    def _inputs(self, frame: Frame, seq: Sequence) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        where = f"frame {frame.index} '{seq.frame_path(frame.index)}'"
        for name in ("id", "velocity"):
            if name not in frame:
                raise SequenceError(f"{where} has no '{name}': splash upsampling follows particles by "
                                    "their persistent id and velocity (`embrun import` gives them to "
                                    "foreign particles)")
        ids = np.asarray(frame["id"]).astype(np.int64)
        if len(ids) and (ids.min() < 0 or ids.max() >= FINE_ID_BASE):
            raise SequenceError(f"{where}: ids must lie in 0..{FINE_ID_BASE - 1}")
        if len(np.unique(ids)) != len(ids):
            raise SequenceError(f"{where}: its ids are not distinct")
        return ids, frame.position.astype(np.float64), frame.velocity.astype(np.float64)

    def _follow_parents(self, ids: np.ndarray, x: np.ndarray, v: np.ndarray, dt: float) -> None:
        """At the frame boundary, move each fine particle whose parent was splash in the last
        frame and is still in this one by its parent's deviation from free flight over the
        frame: the parent's position and velocity now minus those of the same flight from its
        last state (what the coarse simulation's forces did to it). Between frames the fine
        particles stay ballistic; a particle the shift puts into a solid is pushed out."""
        fine, prev, p = self.fine, self.parents, self.params
        if len(fine.x) == 0 or len(prev.id) == 0:
            return
        now = match_ids(ids, prev.id)          # the last frame's splash parents in this frame
        px, pv = fly(prev.x, prev.v, np.full(len(prev.id), fine_radius(self.radius, p.factor)), p.drag,
                     self.gravity, dt, p.substeps, self.solids)
        dx, dv = take(x, now, np.nan) - px, take(v, now, np.nan) - pv
        k = match_ids(prev.id, fine.parent)
        moved = k >= 0
        moved[moved] = now[k[moved]] >= 0
        if not moved.any():
            return
        fine.x[moved] += dx[k[moved]]
        fine.v[moved] += dv[k[moved]]
        fine.x[moved], fine.v[moved] = fly(fine.x[moved], fine.v[moved], fine.radius[moved], p.drag,
                                           self.gravity, 0.0, 1, self.solids)

    def process_frame(self, frame: Frame, seq: Sequence) -> Frame:
        p, r = self.params, self.radius
        ids, x, v = self._inputs(frame, seq)
        # 1. classify
        splash, new, bulk = self.classifier.classify(ids, x, r, self.lo, self.hi, self.device)
        # 2. flight since the previous frame
        dt = 0.0 if self.time is None else frame.time - self.time
        self.time = frame.time
        fine = self.fine
        fine.x, fine.v = fly(fine.x, fine.v, fine.radius, p.drag, self.gravity, dt, p.substeps, self.solids)
        # 3. re-entry into the bulk's level set
        # (the level set of every particle that is not splash: a fine particle landing in a
        # thin film of liquid, too thin to count as bulk, has re-entered it too)
        # and every fine particle of a parent that is no longer splash (back in the input's bulk,
        # or gone): the parent is written again, so its volume must not be there twice
        stays = bulk & ~splash
        liquid = ~splash
        _, phi = BulkField(x[liquid], np.ones(int(liquid.sum()), np.int32), r, self.lo, self.hi,
                           self.device).query(fine.x)
        back = (phi < 0.0) | ~np.isin(fine.parent, ids[splash])
        volume = particle_volume(fine.radius[back])
        reentry_x, reentry_v = fine.x[back], fine.v[back]
        reentry_p = p.drag.rho_liquid * volume[:, None] * reentry_v
        fine.keep(~back)
        if p.follow:
            self._follow_parents(ids, x, v, dt)
        wave_steps = {}
        if self.waves is not None:
            energy = self.waves.advance(dt, x[stays], v[stays], reentry_x, volume, reentry_v)
            wave_steps = {"splash_wave_energy": np.array([energy]),
                          "splash_wave_height": self.waves.waves.height.astype(np.float32),
                          "splash_wave_active": self.waves.waves.active.astype(np.uint8),
                          "splash_wave_grid": self.waves.grid()}
        # 4. upsample the new splash particles
        # (in the order of the parents' ids: the fine ids do not depend on the input's order)
        if new.any():
            born = np.flatnonzero(new)
            born = born[np.argsort(ids[born], kind="stable")]
            support = 4.0 * r
            grads, covs = neighbour_motion(x[born], v[born], x[splash], v[splash], support,
                                           p.neighbourhood * r)
            fx, fv, rf = spawn(x[born], v[born], ids[born], r, p.factor, grads, covs, p.jitter, p.seed,
                               frame.index)
            fx, fv = fly(fx, fv, np.full(len(fx), rf), p.drag, self.gravity, 0.0, 1, self.solids)
            count = len(fx)
            fine.add(fx, fv, rf, np.arange(self.next_fine, self.next_fine + count, dtype=np.int64),
                     np.repeat(ids[born], p.factor))
            self.next_fine += count
        self.parents = ParentStates(ids[splash], x[splash], v[splash])
        # 5. the output frame
        keep = ~splash
        n_bulk, n_fine = int(keep.sum()), len(fine.x)
        attrs = {
            "position": np.concatenate([x[keep], fine.x]).astype(np.float32),
            "velocity": np.concatenate([v[keep], fine.v]).astype(np.float32),
            "id": np.concatenate([ids[keep], fine.id]).astype(np.int64),
            "kind": np.concatenate([np.full(n_bulk, int(ParticleKind.FLUID), np.int32),
                                    np.full(n_fine, int(ParticleKind.SPLASH), np.int32)]),
            "radius": np.concatenate([np.full(n_bulk, r), fine.radius]).astype(np.float32),
        }
        steps = {**frame.steps,
                 "splash_particles": np.array([int(splash.sum())], dtype=np.int64),
                 "splash_fine": np.array([n_fine], dtype=np.int64),
                 "splash_reentries": np.array([len(reentry_x)], dtype=np.int64),
                 "splash_wave_energy": np.array([0.0]),
                 "splash_reentry_position": reentry_x.astype(np.float32).reshape(-1, 3),
                 "splash_reentry_momentum": reentry_p.astype(np.float32).reshape(-1, 3),
                 **wave_steps}
        return Frame(index=frame.index, time=frame.time, attributes=attrs, steps=steps, step=frame.step)


def upsample(seq: Sequence, output=None, params: SplashParams | None = None, device: str = "cpu",
             progress: Progress | None = None, resume: bool = False) -> list[int]:
    """Upsample the splash of every frame of ``seq`` into ``output`` (default ``INPUT/splash``);
    return the frames written. With ``resume``, go on from the last checkpoint of an
    interrupted run into ``output`` (same input and parameters), as if uninterrupted."""
    return SplashUpsampling(params, device).run(seq, output, resume=resume, progress=progress)
