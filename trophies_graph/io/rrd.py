"""rerun recordings (``.rrd``), written with ``rerun-sdk`` (optional extra ``rerun``); open with
``rerun recording.rrd``.

Entities (world z up, metres: ``world`` carries ``ViewCoordinates.RIGHT_HAND_Z_UP``)::

    world/cameras/<camera>                    Transform3D camera → world (static, or one per
                                              frame for a moving camera) + Pinhole (K, image
                                              size, OpenCV axes RDF; distortion not modelled)
    world/cameras/<camera>/image              EncodedImage (JPEG) per frame, with --videos
    world/cameras/<camera>/detections/<p>     Points2D per frame: the session's detections
                                              (distorted image pixels) of person p
    world/cameras/<camera>/reprojection/<p>   LineStrips2D per frame: p's skeleton projected
                                              (with distortion) into the camera
    world/people/<p>/keypoints                Points3D per frame (the session layout's
                                              keypoints; the model's joints without a session)
    world/people/<p>/skeleton                 LineStrips3D per frame: one strip per bone
    world/people/<p>/sigma                    Ellipsoids3D per frame: 1σ of each joint, when
                                              the estimate has ``person<h>/points`` covariances
    world/camera_sigma/<camera>               Ellipsoids3D: 1σ of a static camera's centre
                                              (``camera_center`` covariances)
    world/floor                               Mesh3D: a square on the floor plane
    world/scene_points                        Points3D (static): the estimate's scene points

Timelines: ``frame`` (sequence, the estimate's frame index t from 0) and ``time`` (duration,
``times[t]`` s). Static data carries no timeline. Each person has its colour
(:mod:`trophies_graph.io.colors`); frames where a person is absent have no rows.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trophies_graph.errors import InputError, import_optional
from trophies_graph.io.colors import CAMERA_COLOR, FLOOR_COLOR, SCENE_POINT_COLOR
from trophies_graph.io.gltf import floor_square
from trophies_graph.io.motion import project_track
from trophies_graph.io.video import open_videos
from trophies_graph.storage import atomic_path

__all__ = ["write_rrd", "ellipsoid_axes"]

APPLICATION_ID = "trophies_graph"
_VIDEO_CHUNK = 30  # video frames encoded before they are sent to the recording


def ellipsoid_axes(cov) -> tuple[np.ndarray, np.ndarray]:
    """1σ ellipsoids of covariances ``cov`` (N,3,3) m²: half sizes (N,3) m and rotations (N,3,3)
    (columns = principal axes, det +1)."""
    C = 0.5 * (np.asarray(cov, dtype=np.float64) + np.swapaxes(cov, -1, -2))
    w, V = np.linalg.eigh(C)
    V = V * np.where(np.linalg.det(V) < 0, -1.0, 1.0)[:, None, None]
    return np.sqrt(np.clip(w, 0.0, None)), V


def _quats(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()  # (x, y, z, w)


def _bones(P: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(T, J−1, 2, 3) segments parent → joint of joints P (T, J, 3)."""
    j = np.arange(1, len(parents))
    return np.stack([P[:, parents[j]], P[:, j]], axis=2)


def write_rrd(path, estimate, people, session=None, videos=None, notes: list | None = None) -> Path:
    """Write the recording (entities in the module docstring) atomically.

    ``people``: :class:`~trophies_graph.io.motion.PersonMotion` list; ``session``: detections
    and intrinsics (optional); ``videos``: one video file per session camera (optional, needs
    the session)."""
    rr = import_optional("rerun", "rerun", "rerun export")
    notes = [] if notes is None else notes
    path = Path(path)
    if videos and session is None:
        raise InputError("rerun export: --videos need the session (--session) to know the cameras")
    T = estimate.n_frames
    frames = np.arange(T)
    times = np.asarray(estimate.times, dtype=np.float64)

    def idx(sel):
        return [rr.TimeColumn("frame", sequence=frames[sel]), rr.TimeColumn("time", duration=times[sel])]

    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"{APPLICATION_ID}:{path.stem}", send_properties=False)
        rec.save(str(tmp))
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        _log_cameras(rr, rec, estimate, session, idx)
        _log_people(rr, rec, estimate, people, idx, notes)
        if session is not None:
            _log_detections(rr, rec, estimate, people, session, idx)
            if videos:
                _log_videos(rr, rec, session, videos, T, idx)
        _log_floor_and_scene(rr, rec, estimate, people, notes)
        rec.flush()
        rec.disconnect()
    return path


def _log_cameras(rr, rec, estimate, session, idx) -> None:
    """Cameras (poses, pinholes) and their centres' 1σ ellipsoids."""
    for i, name in enumerate(estimate.camera_names):
        ent = f"world/cameras/{name}"
        P = estimate.w_T_c[:, i]
        if estimate.camera_static[i]:
            rec.log(ent, rr.Transform3D(translation=P[0, :3, 3], mat3x3=P[0, :3, :3]), static=True)
        else:
            rec.send_columns(ent, indexes=idx(slice(None)),
                             columns=rr.Transform3D.columns(translation=P[:, :3, 3], mat3x3=P[:, :3, :3]))
        if session is not None:
            k = session.cameras[i].intrinsics
            rec.log(ent, rr.Pinhole(image_from_camera=k.K, resolution=[k.width, k.height],
                                    camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3,
                                    color=CAMERA_COLOR), static=True)
        else:
            rec.log(ent, rr.Pinhole(fov_y=1.0, aspect_ratio=16 / 9, camera_xyz=rr.ViewCoordinates.RDF,
                                    image_plane_distance=0.3, color=CAMERA_COLOR), static=True)
    cc = estimate.covariances.get("camera_center")
    if cc is not None and len(cc) == len(estimate.camera_names):
        half, R = ellipsoid_axes(cc)
        for i, name in enumerate(estimate.camera_names):
            if estimate.camera_static[i]:
                rec.log(f"world/camera_sigma/{name}", rr.Ellipsoids3D(
                    centers=[estimate.w_T_c[0, i, :3, 3]], half_sizes=[half[i]],
                    quaternions=[rr.Quaternion(xyzw=_quats(R[i:i + 1])[0])], colors=[CAMERA_COLOR]),
                    static=True)


def _log_people(rr, rec, estimate, people, idx, notes) -> None:
    """Each person's 3D keypoints, skeleton and joints' 1σ ellipsoids on the timeline."""
    for m in people:
        base = f"world/people/{m.person_id}"
        pres = np.flatnonzero(m.present)
        if pres.size == 0:
            notes.append(f"rerun: {m.person_id} is not present in any frame")
            continue
        K = m.keypoints.shape[1]
        rec.log(f"{base}/keypoints", rr.Points3D.from_fields(colors=[m.color], radii=0.025), static=True)
        rec.send_columns(f"{base}/keypoints", indexes=idx(pres),
                         columns=rr.Points3D.columns(positions=m.keypoints[pres].reshape(-1, 3)).partition(
                             [K] * len(pres)))
        nb = len(m.parents) - 1
        rec.log(f"{base}/skeleton", rr.LineStrips3D.from_fields(colors=[m.color], radii=0.012), static=True)
        rec.send_columns(f"{base}/skeleton", indexes=idx(pres),
                         columns=rr.LineStrips3D.columns(strips=_bones(m.joints[pres], m.parents).reshape(
                             -1, 2, 3)).partition([nb] * len(pres)))
        cov = estimate.covariances.get(f"person{m.index}/points")
        if cov is not None:
            if cov.shape[1] == m.joints.shape[1]:
                centres = m.joints
            elif cov.shape[1] == K:
                centres = m.keypoints
            else:
                centres = None
                notes.append(f"rerun: covariances of {m.person_id} have {cov.shape[1]} points, neither the "
                             f"{m.joints.shape[1]} joints nor the {K} keypoints; no ellipsoids")
            ok = pres[np.isfinite(cov[pres]).all(axis=(1, 2, 3))] if centres is not None else []
            if len(ok):
                n = cov.shape[1]
                half, R = ellipsoid_axes(cov[ok].reshape(-1, 3, 3))
                rec.log(f"{base}/sigma", rr.Ellipsoids3D.from_fields(colors=[m.color], line_radii=0.002),
                        static=True)
                rec.send_columns(f"{base}/sigma", indexes=idx(ok), columns=rr.Ellipsoids3D.columns(
                    centers=centres[ok].reshape(-1, 3), half_sizes=half, quaternions=_quats(R)).partition(
                    [n] * len(ok)))


def _log_detections(rr, rec, estimate, people, session, idx) -> None:
    """Per camera the detections and the reprojected skeleton of every person."""
    for i, name in enumerate(session.camera_names):
        cam = session.cameras[i]
        for m in people:
            h = session.person_index(m.person_id)
            uv = session.uv[i, :, h]  # (T, K, 2)
            ok = ~np.isnan(uv[..., 0])
            rows = np.flatnonzero(ok.any(axis=1))
            ent = f"world/cameras/{name}/detections/{m.person_id}"
            if rows.size:
                rec.log(ent, rr.Points2D.from_fields(colors=[m.color], radii=4.0), static=True)
                rec.send_columns(ent, indexes=idx(rows), columns=rr.Points2D.columns(
                    positions=uv[rows][ok[rows]]).partition(ok[rows].sum(axis=1)))
            pres = np.flatnonzero(m.present)
            if pres.size:
                puv, pvalid = project_track(cam.intrinsics, estimate.w_T_c[pres, i], m.joints[pres])
                j = np.arange(1, len(m.parents))
                good = pvalid[:, j] & pvalid[:, m.parents[j]]  # (n, J-1)
                seg = np.stack([puv[:, m.parents[j]], puv[:, j]], axis=2)  # (n, J-1, 2, 2)
                ent = f"world/cameras/{name}/reprojection/{m.person_id}"
                rec.log(ent, rr.LineStrips2D.from_fields(colors=[m.color], radii=1.5), static=True)
                rec.send_columns(ent, indexes=idx(pres), columns=rr.LineStrips2D.columns(
                    strips=seg[good]).partition(good.sum(axis=1)))


def _log_floor_and_scene(rr, rec, estimate, people, notes) -> None:
    """Scene points and the floor plane (a square around the people)."""
    sp = estimate.info.get("scene_points")
    if sp is not None and len(np.asarray(sp)):
        sp = np.asarray(sp, dtype=np.float64).reshape(-1, 3)
        rec.log("world/scene_points", rr.Points3D(sp, colors=[SCENE_POINT_COLOR], radii=0.01), static=True)
    if estimate.floor is not None:
        cams = estimate.w_T_c[0, :, :3, 3]
        centre = np.mean([m.joints[m.present].reshape(-1, 3).mean(axis=0) for m in people if m.present.any()]
                         or [cams.mean(axis=0)], axis=0)
        half = max(2.0, 1.2 * float(np.max(np.linalg.norm(cams - centre, axis=1))))
        V, F = floor_square(estimate.floor, centre, half)
        rec.log("world/floor", rr.Mesh3D(vertex_positions=V, triangle_indices=F,
                                         albedo_factor=list(FLOOR_COLOR) + [160]), static=True)
    else:
        notes.append("rerun: the estimate has no floor plane; none logged")


def _log_videos(rr, rec, session, videos, T: int, idx) -> None:
    """Video frame t of camera i → ``world/cameras/<camera>/image`` (JPEG) at frame t."""
    import cv2

    videos = list(videos)
    if len(videos) != session.n_cameras:
        raise InputError(f"videos: {len(videos)} given, the session has {session.n_cameras} cameras "
                         f"{list(session.camera_names)} (one video per camera, in that order)")
    synced = open_videos(videos, frames=range(T))
    for v, cam in zip(synced.infos, session.cameras):
        k = cam.intrinsics
        if (v.width, v.height) != (k.width, k.height):
            raise InputError(f"{v.path}: video is {v.width}×{v.height} px, camera {cam.name}'s image "
                             f"{k.width}×{k.height} px (the video must be the calibrated image)")
    names = session.camera_names
    blobs: list[list[bytes]] = [[] for _ in videos]
    start = 0

    def flush(stop: int) -> None:
        for i, name in enumerate(names):
            rec.send_columns(f"world/cameras/{name}/image", indexes=idx(slice(start, stop)),
                             columns=rr.EncodedImage.columns(blob=blobs[i], media_type=["image/jpeg"] * len(blobs[i])))
            blobs[i].clear()

    for t, imgs in synced.read(np.arange(T)):
        for i, img in enumerate(imgs):
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
            if not ok:
                raise InputError(f"{synced.infos[i].path}: frame {t} could not be encoded as JPEG")
            blobs[i].append(buf.tobytes())
        if t + 1 - start == _VIDEO_CHUNK:  # bounded memory: send every _VIDEO_CHUNK frames
            flush(t + 1)
            start = t + 1
    if start < T:
        flush(T)
