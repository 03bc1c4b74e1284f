"""Importing numbered point files from other tools as an embrun Sequence (``embrun import``).

:func:`import_points` reads the frames :mod:`embrun.io.point_files` finds, takes ids and
velocities from the files where they have them, else matches particles across frames and
differentiates their positions (:mod:`embrun.io.point_tracking`), and writes an ordinary
Sequence (solver ``"import"``) whose ``derived_from`` names the folder, the identity of its
files and the import's parameters, and whose ``scene.import`` says where the frame rate,
radius, ids and velocities came from. Positions are stored as the files hold them (float32,
in file order). Domain: the bounds of all frames, padded by two particle spacings.

Every frame is read and checked before anything is written, so bad input writes nothing;
frames are written atomically, so an import stopped midway leaves complete frames only
(``resume`` continues it, ``force`` starts again). All frames are held in memory while
importing. The caller holds the output's run lock (the CLI does).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from embrun.errors import SceneError, SequenceError
from embrun.io.clear import check_output, clear_previous_sequence
from embrun.io.owned_outputs import claim_outputs
from embrun.io.point_files import PointFile, find_frames, frame_times, read_points
from embrun.io.point_pairs import nearest_spacing
from embrun.io.point_tracking import difference_velocities, match_ids
from embrun.io.sequence import FRAMES_DIR, META_FILE, Frame, Sequence, frame_name
from embrun.io.sequence_writer import Derivation, SequenceMeta, SequenceWriter

PROCESS = "import"


def files_identity(files: list[PointFile]) -> str:
    """A hash of the files' names, sizes and modification times: it changes when they are
    written again."""
    h = hashlib.sha256()
    for f in files:
        st = f.path.stat()
        h.update(f"{f.path.name}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return "sha256:" + h.hexdigest()


def _read_all(files: list[PointFile]) -> list[dict[str, np.ndarray]]:
    frames = [read_points(f.path) for f in files]
    for key in ("velocity", "id"):
        has = [key in fr for fr in frames]
        if any(has) and not all(has):
            k = has.index(not has[0])
            raise SequenceError(f"'{files[k].path}' {'has' if has[k] else 'has no'} {key}, unlike "
                                f"'{files[0].path}'")
    return frames


def _fps_and_times(files: list[PointFile], fps: float | None) -> tuple[float, list[float], str]:
    if fps is not None:
        if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
            raise SceneError(f"must be a finite number > 0, got {fps!r}", param="fps")
        return float(fps), [k / fps for k in range(len(files))], "option"
    times = frame_times(files)
    if times is None:
        raise SceneError("the point files carry no times; give the frame rate", param="fps")
    steps = np.diff(times)
    if len(times) < 2 or not np.all(steps > 0):
        raise SceneError("the times the .pvd gives cannot set the frame rate (fewer than two, or not "
                         "increasing); give it", param="fps")
    return float(1.0 / np.median(steps)), times, "the .pvd collection's times"


def import_points(
    folder: str | Path,
    out: str | Path,
    fps: float | None = None,
    pattern: str | None = None,
    particle_radius: float | None = None,
    up_axis: str = "y",
    reach: float | None = None,
    force: bool = False,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> Sequence:
    """Import the numbered point files in ``folder`` (those matching the glob ``pattern``)
    into the Sequence folder ``out`` and return it.

    ``fps``: the frame rate (required unless the files carry times: ``.vtu`` frames listed in
    a ``.pvd``). ``particle_radius``: default half the median nearest-neighbour distance in
    the first frame. ``reach``: how far a particle may be from its predicted position and
    still be matched (default the particle spacing, 2 radii). ``force`` replaces an earlier
    Sequence in ``out``, ``resume`` continues one (the same import). Bad input raises
    SceneError / SequenceError / OutputExistsError naming the file or parameter."""
    folder, out = Path(folder), Path(out)
    if up_axis not in ("y", "z"):
        raise SceneError(f"must be 'y' or 'z', got {up_axis!r}", param="up_axis")
    if particle_radius is not None and not (math.isfinite(particle_radius) and particle_radius > 0):
        raise SceneError(f"must be a finite number > 0, got {particle_radius!r}", param="particle_radius")
    if reach is not None and not (math.isfinite(reach) and reach > 0):
        raise SceneError(f"must be a finite number > 0, got {reach!r}", param="reach")
    files = find_frames(folder, pattern)
    fps_value, times, fps_source = _fps_and_times(files, fps)
    exists = check_output(out, force, resume)
    frames = _read_all(files)
    positions = [fr["position"] for fr in frames]
    has_velocity, has_ids = "velocity" in frames[0], "id" in frames[0]
    if not has_velocity and len(frames) < 2:
        raise SequenceError(f"'{files[0].path}' is the only frame and has no velocity: velocities by "
                            "differences need two frames or more")
    info: dict[str, Any] = {"files": files[0].group.replace("#", "*"), "frames": len(files),
                            "first_number": files[0].number, "fps_source": fps_source}
    if particle_radius is None:
        spacing = nearest_spacing(positions[0])
        if spacing is None:
            raise SceneError(f"cannot be estimated from '{files[0].path}' (fewer than two distinct "
                             "points); give it", param="particle_radius")
        radius = spacing / 2
        info["particle_radius_source"] = "estimated: half the median nearest-neighbour distance in frame 0"
    else:
        radius = float(particle_radius)
        info["particle_radius_source"] = "option"
    match_reach = 2 * radius if reach is None else float(reach)
    if has_ids:
        ids = [fr["id"] for fr in frames]
        info["ids"] = "from the files"
    else:
        ids, appeared = match_ids(positions, match_reach)
        info["ids"] = "matched across frames (nearest predicted position, greedy one-to-one)"
        info["ids_appeared"] = appeared
    if has_velocity:
        velocities = [fr["velocity"] for fr in frames]
        info["velocity"] = "from the files"
    else:
        velocities, lonely = difference_velocities(positions, ids, times)
        info["velocity"] = "finite differences (central; second-order one-sided at a particle's ends)"
        info["velocity_unknown"] = lonely
    nonempty = [p for p in positions if len(p)]
    if not nonempty:
        raise SequenceError(f"every point file in '{folder}' is empty")
    lo = np.min([p.min(axis=0) for p in nonempty], axis=0) - 4 * radius
    hi = np.max([p.max(axis=0) for p in nonempty], axis=0) + 4 * radius
    params = {"fps": fps, "pattern": pattern, "particle_radius": particle_radius, "up_axis": up_axis,
              "reach": reach}
    meta = SequenceMeta(solver=PROCESS, fps=fps_value, particle_radius=radius,
                        domain={"min": lo.tolist(), "max": hi.tolist()}, up_axis=up_axis,
                        attributes=["position", "velocity", "id"],
                        scene={"name": folder.name, "up_axis": up_axis, "import": info},
                        derived_from=Derivation(str(folder), files_identity(files), PROCESS, params))
    SequenceWriter.remove_stale_temps(out)
    writer = SequenceWriter.resume(out, meta) if resume else None
    todo = [k for k in range(len(files)) if writer is None or not writer.frame_complete(k)]
    if force and exists and not resume:
        clear_previous_sequence(out)
    claim_outputs(out, ([] if resume else [out / META_FILE]) + [out / FRAMES_DIR / frame_name(k) for k in todo])
    if writer is None:
        writer = SequenceWriter.create(out, meta)
    id_type = np.int32 if max((int(i.max()) for i in ids if len(i)), default=0) < 2**31 else np.int64
    try:
        for done, k in enumerate(todo):
            writer.write_frame(Frame(index=k, time=float(times[k]), attributes={
                "position": positions[k], "velocity": velocities[k].astype(np.float32),
                "id": ids[k].astype(id_type)}))
            if progress is not None:
                progress(done + 1, len(todo))
    finally:
        writer.close()
    return writer.sequence()
