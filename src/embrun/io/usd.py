"""One USD stage for a whole Sequence (usd-core): time-sampled particles and surface mesh.

``/World/Particles`` is a ``UsdGeom.Points`` with time samples of ``points``,
``velocities``, ``widths`` (= 2 x particle radius), ``ids`` and a vertex-interpolated
``primvars:density`` (plus other scalar attributes as primvars). When the Sequence has
surface meshes (``embrun surface``), ``/World/Surface`` is a ``UsdGeom.Mesh`` with
time-sampled topology, ``points``, ``normals`` and ``velocities``. Time code =
frame time x fps, ``timeCodesPerSecond = framesPerSecond = fps``, ``upAxis`` from the
Sequence, ``metersPerUnit = 1`` (embrun works in SI units). Written as binary .usdc.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from embrun.io.atomic import atomic_path
from embrun.io.sequence import Sequence
from embrun.io.surface_mesh import SurfaceMesh, read_surface_mesh, surface_mesh_path

_SKIP_PRIMVARS = ("position", "velocity", "id")


def time_code(seq: Sequence, time: float) -> float:
    return float(time) * seq.fps


def _scalar_type(a: np.ndarray):
    return Sdf.ValueTypeNames.IntArray if a.dtype.kind in "iub" else Sdf.ValueTypeNames.FloatArray


def _to_vt(a: np.ndarray):
    if a.dtype.kind in "iub":
        return Vt.IntArray.FromNumpy(np.ascontiguousarray(a, dtype=np.int32))
    return Vt.FloatArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32))


def _vec3(a: np.ndarray):
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32))


def _write_mesh_sample(mesh: UsdGeom.Mesh, m: SurfaceMesh, tc: float) -> None:
    mesh.GetFaceVertexCountsAttr().Set(
        Vt.IntArray.FromNumpy(np.full(len(m.triangles), 3, dtype=np.int32)), tc)
    mesh.GetFaceVertexIndicesAttr().Set(
        Vt.IntArray.FromNumpy(np.ascontiguousarray(m.triangles.reshape(-1), dtype=np.int32)), tc)
    mesh.GetPointsAttr().Set(_vec3(m.vertices), tc)
    if m.normals is not None:
        mesh.GetNormalsAttr().Set(_vec3(m.normals), tc)
    if m.velocity is not None:
        mesh.GetVelocitiesAttr().Set(_vec3(m.velocity), tc)


def write_usd(seq: Sequence, path: str | Path, frames: list[int],
              progress: Callable[[int, int], None] | None = None) -> Path:
    """Write frames ``frames`` of ``seq`` into one stage at ``path`` (atomic)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        stage = Usd.Stage.CreateNew(str(tmp))
        fps = seq.fps
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if seq.meta.get("up_axis") == "z"
                               else UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        world = UsdGeom.Xform.Define(stage, "/World")
        stage.SetDefaultPrim(world.GetPrim())
        points = UsdGeom.Points.Define(stage, "/World/Particles")
        pv_api = UsdGeom.PrimvarsAPI(points)
        mesh = None
        width = 2.0 * seq.particle_radius
        codes = []
        for k, i in enumerate(frames):
            fr = seq[i]
            tc = time_code(seq, fr.time)
            codes.append(tc)
            n = len(fr)
            points.GetPointsAttr().Set(_vec3(fr.position), tc)
            if "velocity" in fr:
                points.GetVelocitiesAttr().Set(_vec3(fr.velocity), tc)
            points.GetWidthsAttr().Set(_to_vt(np.full(n, width, dtype=np.float32)), tc)
            if "id" in fr:
                points.GetIdsAttr().Set(
                    Vt.Int64Array.FromNumpy(fr["id"].astype(np.int64)), tc)
            for name, a in fr.attributes.items():
                if name in _SKIP_PRIMVARS or a.ndim != 1 or len(a) != n:
                    continue
                pv = pv_api.GetPrimvar(name)
                if not pv:
                    pv = pv_api.CreatePrimvar(name, _scalar_type(a), UsdGeom.Tokens.vertex)
                pv.Set(_to_vt(a), tc)
            mesh_file = surface_mesh_path(seq.path, i)
            if mesh_file.is_file():
                if mesh is None:
                    mesh = UsdGeom.Mesh.Define(stage, "/World/Surface")
                    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
                _write_mesh_sample(mesh, read_surface_mesh(mesh_file), tc)
            elif mesh is not None:  # no surface for this frame: an empty mesh, not a stale one
                _write_mesh_sample(mesh, SurfaceMesh.empty(), tc)
            if progress is not None:
                progress(k + 1, len(frames))
        if codes:
            stage.SetStartTimeCode(min(codes))
            stage.SetEndTimeCode(max(codes))
        stage.GetRootLayer().Save()
        del stage
    return path
