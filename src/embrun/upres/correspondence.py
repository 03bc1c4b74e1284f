"""The correspondence between two runs of a scene, as per-particle displacements.

For each frame of run A, the frame of run B that the key-event time warp pairs it with
(:mod:`embrun.upres.align`), both liquids' SDFs on the runs' common grid
(:mod:`embrun.upres.sdf`), and the flow between them (:mod:`embrun.upres.flow`), sampled
trilinearly at A's particles, then each particle near A's surface projected onto its level of
B's liquid on SDFs finer than the flow's grid (:mod:`embrun.upres.level_projection`):

- :func:`correspond` (A a low-resolution run, B the high-resolution one): the displacement
  that carries each LR particle onto the HR liquid is the particle attribute
  ``target_displacement`` (m) of a new Sequence, by default ``LR/correspondence`` (all LR
  attributes kept, plus ``target_consistency``: the forward-backward consistency error
  sampled there, m). The new Sequence is derived from the LR run; the HR run's path and
  metadata identity and the HR frame paired with each LR frame are in its parameters, so
  resuming refuses another HR run.
- :func:`interpolate` (two runs of different parameters): A's particles carried ``alpha``
  of the way along the flow, the other attributes A's; alpha 0 is A bitwise.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from embrun.errors import SequenceError
from embrun.io.sequence import Frame, Sequence
from embrun.io.sequence_writer import SequenceMeta, meta_identity
from embrun.post.base import Progress, SequencePostProcess
from embrun.upres.align import align
from embrun.upres.checks import check_integer, check_number
from embrun.upres.flow import Flow, FlowParams, sdf_flow
from embrun.upres.grid import common_grid, sample_field
from embrun.upres.level_projection import ProjectionParams, project_levels
from embrun.upres.sdf import REACH, liquid_sdf


@dataclass
class PairParams:
    """How two runs are put in correspondence."""

    #: cells of the common grid along the domain's longest side
    cells: int = 64
    #: pair frames through key events (False: frame i with frame i)
    align: bool = True
    #: how far from the interface the SDFs are distances, in cells
    reach: float = REACH
    flow: FlowParams = field(default_factory=FlowParams)
    project: ProjectionParams = field(default_factory=ProjectionParams)

    def check(self) -> None:
        check_integer("cells", self.cells, 4, 1024)
        check_number("reach", self.reach, 1)
        self.flow.check()
        self.project.check()


class _Paired(SequencePostProcess):
    """A post-process of run A that reads, for each of its frames, the paired frame of B."""

    def __init__(self, other: Sequence, params: Any = None) -> None:
        super().__init__(params)
        self.other = other
        self.pairs: list[int] | None = None
        self.grid = None
        self.fine_grid = None

    def prepare(self, seq: Sequence) -> None:
        """The common grid and the frame pairing of ``seq`` (A) with the other run."""
        p = self.pair_params()
        self.grid = common_grid(seq, self.other, p.cells)
        self.fine_grid = common_grid(seq, self.other, p.cells * p.project.refine)
        if len(self.other) == 0:
            raise SequenceError(f"'{self.other.path}' has no frames")
        if self.pair_params().align:
            _, self.pairs = align(seq, self.other)
        else:
            self.pairs = [min(i, len(self.other) - 1) for i in range(len(seq))]

    def pair_params(self) -> PairParams:
        """How the two runs are paired (the parameters, or a part of them)."""
        return self.params

    def params_json(self) -> dict[str, Any]:
        return {**asdict(self.params), "other": str(self.other.path), "other_identity": meta_identity(self.other.meta),
                "paired_frames": self.pairs}

    def flow_of(self, frame: Frame, seq: Sequence) -> Flow:
        """The flow from this frame of A to its paired frame of B."""
        p = self.pair_params()
        other = self.other[self.pairs[frame.index]]
        phi_a = liquid_sdf(frame.position, seq.particle_radius, self.grid, p.reach, seq.bounds)
        phi_b = liquid_sdf(other.position, self.other.particle_radius, self.grid, p.reach, self.other.bounds)
        return sdf_flow(phi_a, phi_b, self.grid, p.flow)

    def displacement_of(self, frame: Frame, seq: Sequence) -> tuple[np.ndarray, Flow]:
        """The displacement (N, 3) of this frame's particles onto B's liquid (the flow, then
        the projection onto their levels), and the flow."""
        flow = self.flow_of(frame, seq)
        pos = frame.position
        d = sample_field(flow.forward, self.grid, pos)
        proj = self.pair_params().project
        if proj.steps == 0 or len(pos) == 0:
            return d, flow
        grid, spacing = self.fine_grid, 2.0 * seq.particle_radius
        reach = proj.sdf_reach(spacing, self.grid.h, grid.h)
        other = self.other[self.pairs[frame.index]]
        phi_a = liquid_sdf(pos, seq.particle_radius, grid, reach, seq.bounds)
        phi_b = liquid_sdf(other.position, self.other.particle_radius, grid, reach, self.other.bounds)
        depth = sample_field(phi_a, grid, pos)
        return project_levels(pos, d, depth, phi_b, grid, spacing, self.grid.h, proj), flow

    def run(self, seq: Sequence, output: str | Path | None = None, frames: list[int] | None = None,
            resume: bool = False, progress: Progress | None = None) -> list[int]:
        self.prepare(seq)
        return super().run(seq, output, frames, resume, progress)


class Correspondence(_Paired):
    """LR frames with ``target_displacement`` and ``target_consistency`` towards HR."""

    name = "correspondence"
    params_type = PairParams

    def output_meta(self, meta: SequenceMeta) -> SequenceMeta:
        extra = [a for a in ("target_displacement", "target_consistency") if a not in meta.attributes]
        return replace(meta, attributes=[*meta.attributes, *extra])

    def process_frame(self, frame: Frame, seq: Sequence) -> Frame:
        d, flow = self.displacement_of(frame, seq)
        c = sample_field(flow.consistency, self.grid, frame.position)
        return replace(frame, attributes={**frame.attributes, "target_displacement": d.astype(np.float32),
                                          "target_consistency": c.astype(np.float32)})


@dataclass
class InterpolateParams:
    #: the fraction of the way from A to B, 0 to 1
    alpha: float = 0.5
    pair: PairParams = field(default_factory=PairParams)

    def check(self) -> None:
        check_number("alpha", self.alpha, 0, 1)
        self.pair.check()


class Interpolation(_Paired):
    """A's frames with the particles carried alpha of the way along the flow to B."""

    name = "interpolate"
    params_type = InterpolateParams

    def pair_params(self) -> PairParams:
        return self.params.pair

    def process_frame(self, frame: Frame, seq: Sequence) -> Frame:
        if self.params.alpha == 0:
            return frame
        d, _ = self.displacement_of(frame, seq)
        pos = frame.position
        moved = (pos.astype(np.float64) + self.params.alpha * d.astype(np.float64)).astype(pos.dtype)
        return replace(frame, attributes={**frame.attributes, "position": moved})


def correspond(lr: Sequence, hr: Sequence, output: str | Path | None = None, params: PairParams | None = None,
               frames: list[int] | None = None, resume: bool = False, progress: Progress | None = None) -> Sequence:
    """The LR run's frames with each particle's ``target_displacement`` towards the HR run
    (module notes), written to ``output`` (default ``LR/correspondence``); the new Sequence."""
    process = Correspondence(hr, params)
    process.run(lr, output, frames, resume, progress)
    return Sequence(Path(output) if output is not None else lr.path / Correspondence.name)


def interpolate(a: Sequence, b: Sequence, alpha: float, output: str | Path, params: PairParams | None = None,
                resume: bool = False, progress: Progress | None = None) -> Sequence:
    """Run A carried ``alpha`` of the way towards run B (module notes), written to ``output``."""
    process = Interpolation(b, InterpolateParams(alpha, params or PairParams()))
    process.run(a, output, resume=resume, progress=progress)
    return Sequence(output)
