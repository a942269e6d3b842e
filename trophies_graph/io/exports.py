"""Exports of an :class:`~trophies_graph.estimate.Estimate` into files other tools open.

One entry point, :func:`write_exports`, used by ``trophies-graph export`` and ``solve --export``::

    write_exports(estimate, session, formats, out_dir, model=None, overwrite=False,
                  videos=None, frame=None, units="m") -> ExportResult

Formats (:data:`FORMATS`), the files each writes into ``out_dir`` (``<person>`` is the person id
made file-name safe) and the module whose docstring states its conventions:

==========  ==============================  =============================================  ========
format      files                           what, module                                   extra
==========  ==============================  =============================================  ========
trc         <person>.trc                    OpenSim / Pose2Sim markers, y up (io.trc)
c3d         <person>.c3d                    markers, mm, z up (io.c3d)                     c3d
smpl        <person>_smpl.npz               SMPL parameters for smplx (io.estimate_export)
bvh         <person>.bvh                    skeleton animation, y up (io.bvh)
gltf        <person>.glb                    animated skinned skeleton (io.gltf)
gltf-scene  scene.glb                       the scene at one frame (io.gltf)
rerun       recording.rrd                   rerun recording (io.rrd)                       rerun
video       <camera>_reprojection.mp4       reprojection video per camera (viz.reprojection)
==========  ==============================  =============================================  ========

Before anything is written: the formats are known, the optional packages they need import (else
:class:`~trophies_graph.errors.MissingExtraError` naming the extra), the estimate and the session
belong together (:func:`~trophies_graph.io.motion.check_session_matches`), every person's model
reproduces its joints (:func:`~trophies_graph.io.motion.resolve_model`), formats that need the
session have it, and no output exists unless ``overwrite`` (else :class:`InputError` listing the
files). Every file is written under a temporary name and renamed when complete, so a failure
leaves no partial file. What was drawn instead of what (capsules for a model without a mesh, a
person absent from the scene frame, no floor) is returned in ``ExportResult.notes``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from trophies_graph.errors import InputError, TrophiesGraphError, import_optional
from trophies_graph.estimate import Estimate
from trophies_graph.io.bvh import write_person_bvh
from trophies_graph.io.c3d import write_person_c3d
from trophies_graph.io.estimate_export import write_smpl_person
from trophies_graph.io.gltf import write_animated_glb, write_scene_glb
from trophies_graph.io.motion import check_session_matches, file_stems, frame_rate, prepare_people
from trophies_graph.io.reprojection import write_reprojection_videos
from trophies_graph.io.rrd import write_rrd
from trophies_graph.io.trc import write_person_trc

__all__ = ["ExportError", "ExportFormat", "ExportResult", "FORMATS", "check_exports", "export_paths", "write_exports"]


class ExportError(TrophiesGraphError):
    """An export could not be written (unwritable folder, disk full, ...); names the path."""


@dataclass(frozen=True)
class ExportFormat:
    """``pattern``: file name, with ``{person}`` or ``{camera}`` for one file per person / camera;
    ``needs_session``: cannot be written without the session; ``extra``: (module, pip extra) of
    the optional package it needs."""

    name: str
    pattern: str
    description: str
    needs_session: bool = False
    extra: tuple[str, str] | None = None


FORMATS: dict[str, ExportFormat] = {f.name: f for f in (
    ExportFormat("trc", "{person}.trc", "OpenSim / Pose2Sim marker trajectories (y up)"),
    ExportFormat("c3d", "{person}.c3d", "C3D markers (mm, z up)", extra=("ezc3d", "c3d")),
    ExportFormat("smpl", "{person}_smpl.npz", "SMPL parameters per person (smplx's arguments)"),
    ExportFormat("bvh", "{person}.bvh", "BVH skeleton animation (y up, metres)"),
    ExportFormat("gltf", "{person}.glb", "animated skinned skeleton (glTF binary)"),
    ExportFormat("gltf-scene", "scene.glb", "the scene at one frame (glTF binary)"),
    ExportFormat("rerun", "recording.rrd", "rerun recording", extra=("rerun", "rerun")),
    ExportFormat("video", "{camera}_reprojection.mp4", "reprojection video per camera", needs_session=True),
)}


@dataclass
class ExportResult:
    """``files`` {format: [paths written]}; ``notes``: what was drawn instead of what."""

    files: dict[str, list[Path]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def all_files(self) -> list[Path]:
        return [p for ps in self.files.values() for p in ps]


def _check_formats(formats) -> list[str]:
    if isinstance(formats, str):
        formats = [formats]
    formats = list(dict.fromkeys(formats or ()))
    if not formats:
        raise InputError(f"export: no format given; formats: {', '.join(FORMATS)}")
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise InputError(f"export: unknown format(s) {unknown}; formats: {', '.join(FORMATS)}")
    return formats


def export_paths(formats, out_dir, people_stems: Sequence[str], camera_names: Sequence[str]) -> dict[str, list[Path]]:
    """The files each format writes into ``out_dir`` for these people and cameras."""
    out_dir = Path(out_dir)
    paths = {}
    for f in _check_formats(formats):
        pat = FORMATS[f].pattern
        if "{person}" in pat:
            paths[f] = [out_dir / pat.format(person=s) for s in people_stems]
        elif "{camera}" in pat:
            paths[f] = [out_dir / pat.format(camera=c) for c in camera_names]
        else:
            paths[f] = [out_dir / pat]
    return paths


def check_exports(formats, out_dir, person_ids: Sequence[str], camera_names: Sequence[str], *,
                  has_session: bool = True, overwrite: bool = False, videos=None) -> list[str]:
    """The checks :func:`write_exports` makes before writing, for people and cameras known in
    advance (``solve --export`` runs them before solving): known formats, their optional
    packages, the session where a format needs it, no existing output unless ``overwrite``.
    Returns the formats (duplicates removed)."""
    formats = _check_formats(formats)
    for f in formats:
        if FORMATS[f].needs_session and not has_session:
            raise InputError(f"export {f}: needs the session the estimate was solved from (--session)")
        if FORMATS[f].extra:
            import_optional(*FORMATS[f].extra, f"export format {f!r}")
    if videos and not has_session:
        raise InputError("export: --videos need the session (--session) to know the cameras")
    if videos and not {"video", "rerun"} & set(formats):
        raise InputError("export: --videos are used by the video and rerun formats only")
    paths = export_paths(formats, out_dir, file_stems(person_ids), camera_names)
    existing = [str(p) for ps in paths.values() for p in ps if p.exists()]
    if existing and not overwrite:
        raise InputError(f"export: {len(existing)} output file(s) exist: {', '.join(existing)} "
                         "(pass --overwrite / overwrite=True to replace them)")
    return formats


def _prepare_dir(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExportError(f"{out_dir}: cannot create the export folder ({exc.strerror or exc})") from None
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise ExportError(f"{out_dir}: the export folder is not writable")


def write_exports(estimate, session, formats, out_dir, *, model=None, overwrite: bool = False, videos=None,
                  frame: int | None = None, units: str = "m") -> ExportResult:
    """Write ``formats`` of ``estimate`` into ``out_dir`` (see the module docstring).

    ``session``: the session it was solved from, or None (then markers are the model's joints and
    the ``video`` format is unavailable); ``model``: the body model (name, path or BodyModel; None:
    the one named in the estimate); ``videos``: one video per session camera for ``video`` and
    ``rerun``; ``frame``: the frame of ``gltf-scene`` (default: the middle frame); ``units``:
    TRC units, "m" or "mm".
    """
    if not isinstance(estimate, Estimate):
        raise InputError(f"export: expected an Estimate, got {type(estimate).__name__}")
    if units not in ("m", "mm"):
        raise InputError(f"export: TRC units must be 'm' or 'mm', got {units!r}")
    out_dir = Path(out_dir)
    formats = check_exports(formats, out_dir, [p.person_id for p in estimate.people], estimate.camera_names,
                            has_session=session is not None, overwrite=overwrite, videos=videos)
    if session is not None:
        check_session_matches(estimate, session)
    T = estimate.n_frames
    frame = T // 2 if frame is None else int(frame)
    if not 0 <= frame < T:
        raise InputError(f"export: frame {frame} out of range (the estimate has {T} frames, 0..{T - 1})")
    rate = frame_rate(estimate.times, fallback=float((session.info.get("fps") if session else None) or 30.0))
    people = prepare_people(estimate, session, model)
    paths = export_paths(formats, out_dir, [m.stem for m in people], estimate.camera_names)
    _prepare_dir(out_dir)

    result = ExportResult()
    try:
        for f in formats:
            result.files[f] = _write_format(f, paths[f], estimate, session, people, rate, frame, units, videos,
                                            result.notes)
    except OSError as exc:
        raise ExportError(f"{exc.filename or out_dir}: cannot write the export ({exc.strerror or exc})") from None
    return result


def _write_format(f, paths, estimate, session, people, rate, frame, units, videos, notes) -> list[Path]:
    times = estimate.times
    if "{person}" in FORMATS[f].pattern:  # no file for a person who is never present
        pairs = [(p, m) for p, m in zip(paths, people) if m.present.any()]
        notes += [f"{f}: {m.person_id} is not present in any frame; no file" for m in people if not m.present.any()]
        paths, people = [p for p, _ in pairs], [m for _, m in pairs]
    if f == "trc":
        return [write_person_trc(p, m, rate, times, units=units) for p, m in zip(paths, people)]
    if f == "c3d":
        return [write_person_c3d(p, m, rate) for p, m in zip(paths, people)]
    if f == "smpl":
        return [write_smpl_person(p, m, times, rate) for p, m in zip(paths, people)]
    if f == "bvh":
        return [write_person_bvh(p, m, rate) for p, m in zip(paths, people)]
    if f == "gltf":
        return [write_animated_glb(p, m, times) for p, m in zip(paths, people)]
    if f == "gltf-scene":
        return [write_scene_glb(paths[0], estimate, people, frame, session, notes)]
    if f == "rerun":
        return [write_rrd(paths[0], estimate, people, session, videos, notes)]
    if f == "video":
        return write_reprojection_videos(paths, estimate, session, people, rate, videos)
    raise InputError(f"export: unknown format {f!r}")  # unreachable: formats were checked
