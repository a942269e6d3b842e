"""The figures one take is judged by (``report.json``) and its picture (``report.png``).

Reprojection: the distance (calibrated image pixels) between a session detection (keypoint
confidence ≥ :data:`MIN_CONFIDENCE`) and the solved body's keypoint projected through the
estimate's camera (:func:`trophies_graph.pipeline.video.reprojection_errors`). Keys:

- ``people`` (ids), ``frames`` (T), ``cameras`` (names); ``reproj_median_px`` (every
  participant's detections);
- ``per_person[id]``: ``reproj_median_px`` (all its detections), ``per_camera_px[camera]``
  (null where the camera never sees it), ``coverage`` (fraction of the T frames in which the
  person is reconstructed from ≥ 2 cameras), ``frames_reconstructed``;
- ``assigned_fraction``: of the detections whose confidence (mean over its keypoints, 0 for a
  missing keypoint) is ≥ :data:`MIN_CONFIDENCE` and that are not reported as bystanders, the
  fraction assigned to a reconstructed person whose reprojection lies within
  :data:`ASSIGNED_PX` of the detection: the median over the detection's own confident keypoints
  (as the detector gave them, before any outlier keypoint was dropped; left and right as given
  or exchanged, whichever fits) of the distance to the person's reprojected keypoint. (The
  coordinate-wise median of the keypoints is not used as "the detection's median keypoint": it
  jumps between the upper and lower body when those form two clusters.);
- ``bystander_fraction``: of all detections with confidence ≥ :data:`MIN_CONFIDENCE`, the
  fraction reported as bystanders; ``bystanders``: list of {camera, frames, box, reason, …};
- ``wall_s``: seconds per stage (and ``total``);
- also ``warnings`` (cameras and frames named), ``detector`` (name, ms per frame and camera),
  ``camera_source``, ``solve`` (iterations, residuals), ``cameras_vs_calibration`` (the solved
  cameras against the calibration file, :func:`compare_cameras`) or, with
  ``cameras_from_people``, ``selfcal`` (the same comparison after a Sim(3): the figure that
  counts there).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.init.participants import mirror_permutation
from trophies_graph.io.calibration import Calibration, match_cameras, read_calibration
from trophies_graph.metrics import align_cameras, rotation_angle_deg
from trophies_graph.pipeline.video import projected_keypoints, reprojection_errors
from trophies_graph.session import apply_affine
from trophies_graph.storage import atomic_path
from trophies_graph.viz.plots import draw_cameras_and_bodies

__all__ = ["ASSIGNED_PX", "MIN_CONFIDENCE", "build_report", "detection_confidence", "report_figure"]

#: Keypoint / detection confidence that counts (MediaPipe visibility, OpenPose score).
MIN_CONFIDENCE = 0.5
#: A detection is assigned well when the person's reprojection lies this close (px).
ASSIGNED_PX = 25.0
#: Colours of people 0, 1, … in the picture.
COLOURS = ("tab:red", "tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def _num(x):
    x = float(x)
    return x if np.isfinite(x) else None


def detection_confidence(keypoints: np.ndarray) -> np.ndarray:
    """(C, T, P) mean keypoint confidence of each detection (0 for missing keypoints and slots);
    ``keypoints`` (C, T, P, K, 3)."""
    return np.nan_to_num(keypoints[..., 2], nan=0.0).mean(-1)


def build_report(session, estimate, model, raw, people, *, wall_s: dict, selfcal=None, calibration=None,
                 solve=None) -> dict:
    """The report of one take (module docstring): ``session`` and ``estimate`` of the
    participants, ``raw`` every detection (:class:`~trophies_graph.detect.frontend.RawDetections`),
    ``people`` (:class:`~trophies_graph.init.participants.People`)."""
    C, T, H = session.n_cameras, session.n_frames, len(session.people)
    err = reprojection_errors(session, estimate, model)                      # (C, T, H, K)
    conf_ok = session.conf >= MIN_CONFIDENCE
    use = conf_ok & np.isfinite(err)
    index = people.association.index                                          # (C, T, H)
    per_person = {}
    for h, pid in enumerate(session.people):
        e = err[:, :, h][use[:, :, h]]
        views = (index[:, :, h] >= 0).sum(0)
        per_person[pid] = {
            "reproj_median_px": _num(np.median(e)) if e.size else None,
            "per_camera_px": {n: (_num(np.median(err[c, :, h][use[c, :, h]])) if use[c, :, h].any() else None)
                              for c, n in enumerate(session.camera_names)},
            "coverage": float(np.mean(views >= 2)),
            "frames_reconstructed": int((views >= 2).sum()),
            "detections_per_camera": {n: int((index[c, :, h] >= 0).sum()) for c, n in enumerate(session.camera_names)},
        }
    # detections: confident ones, bystanders, well-assigned
    dets = raw.detections
    dconf = detection_confidence(dets.keypoints)
    slot = np.arange(dconf.shape[2])[None, None, :] < dets.n_people[..., None]
    eligible = slot & (dconf >= MIN_CONFIDENCE)
    byst = people.bystander_detections & eligible
    rest = eligible & ~byst
    good = np.zeros_like(rest)
    proj = projected_keypoints(session, estimate, model)                             # (C, T, H, K, 2)
    perm = mirror_permutation(session.layout)
    for c in range(C):
        for t in range(T):
            for h in range(H):
                j = index[c, t, h]
                if j < 0 or not rest[c, t, j]:
                    continue
                z = dets.keypoints[c, t, j]
                best = np.inf
                for order in (np.arange(len(perm)), perm):
                    zz = z[order]
                    ok = (np.nan_to_num(zz[:, 2]) >= MIN_CONFIDENCE) & np.isfinite(proj[c, t, h]).all(-1)
                    if ok.any():
                        best = min(best, float(np.median(np.linalg.norm(zz[ok, :2] - proj[c, t, h][ok], axis=-1))))
                good[c, t, j] = best <= ASSIGNED_PX
    n_el, n_rest = int(eligible.sum()), int(rest.sum())
    rep = {
        "people": list(session.people),
        "frames": int(T),
        "cameras": list(session.camera_names),
        "reproj_median_px": _num(np.median(err[use])) if use.any() else None,
        "per_person": per_person,
        "assigned_fraction": float(good.sum() / n_rest) if n_rest else None,
        "bystander_fraction": float(byst.sum() / n_el) if n_el else None,
        "bystanders": people.bystanders,
        "wall_s": dict(wall_s),
        "warnings": list(people.warnings) + [
            f"camera {f['camera']!r}: the detector failed at video frame {f['frame']} ({f['error']}); that camera "
            "has no detections from there on" for f in raw.failures],
        "detections": {"confident": n_el, "bystanders": int(byst.sum()), "assigned_within_px": int(good.sum()),
                       "min_confidence": MIN_CONFIDENCE, "assigned_px": ASSIGNED_PX},
        "detector": {"name": raw.detector, "ms_per_frame_per_camera": raw.ms_per_frame,
                     "ms_per_frame_per_camera_median": float(np.median(raw.detect_ms)) if raw.detect_ms.size else None,
                     "settings": {k: v for k, v in raw.settings.items() if isinstance(v, (int, float, str, bool))}},
        "video_frames": [int(f) for f in raw.frames],
        "fps": raw.fps,
        "camera_source": session.cameras[0].pose_source,
        "people_info": {k: v for k, v in people.info.items() if k != "candidates"},
    }
    if solve is not None:
        rep["solve"] = {"iterations": int(solve.iterations), "initial_error": float(solve.initial_error),
                        "final_error": float(solve.final_error), "wall_s": float(solve.wall_s),
                        "residual_median_px": _num(solve.residuals["median_px"]),
                        "rejected_fraction": float(solve.residuals["rejected_fraction"])}
    if calibration is not None and selfcal is None:
        rep["cameras_vs_calibration"] = compare_cameras(estimate, calibration, session.camera_names)
    if selfcal is not None and calibration is not None:
        rep["selfcal"] = compare_cameras(estimate, calibration, session.camera_names)
        rep["selfcal"]["scale_source"] = selfcal.scale_source
        rep["selfcal"]["warnings"] = list(selfcal.info.get("warnings", []))
    return rep


def compare_cameras(estimate, calibration, names) -> dict:
    """The estimate's static cameras against a calibration file's, after the Sim(3) that best maps
    our camera centres onto the file's (``metrics.align_cameras(..., with_scale=True)``): rotation
    error (deg) and centre error (cm) per camera, their maxima, and the scale of the alignment;
    also the largest differences without any alignment (``unaligned_*``: how far a solve moved
    the cameras from the file)."""
    cal = calibration if isinstance(calibration, Calibration) else read_calibration(calibration)
    cal = match_cameras(cal, names, "cameras")
    ours = np.asarray(estimate.w_T_c[0])
    ref = np.asarray(cal.w_T_c)
    S = align_cameras(ours, ref, with_scale=True)
    R = S.R @ ours[:, :3, :3]
    rot = np.array([rotation_angle_deg(R[i], ref[i, :3, :3]) for i in range(len(names))])
    cen = np.linalg.norm(S.s * ours[:, :3, 3] @ S.R.T + S.t - ref[:, :3, 3], axis=1)
    direct_rot = np.array([rotation_angle_deg(ours[i, :3, :3], ref[i, :3, :3]) for i in range(len(names))])
    direct_cen = np.linalg.norm(ours[:, :3, 3] - ref[:, :3, 3], axis=1)
    return {"unaligned_max_rotation_deg": float(direct_rot.max()), "unaligned_max_centre_cm": float(100 * direct_cen.max()),
            "rotation_err_deg": {n: float(r) for n, r in zip(names, rot)},
            "centre_err_cm": {n: float(100 * c) for n, c in zip(names, cen)},
            "max_rotation_err_deg": float(rot.max()), "max_centre_err_cm": float(100 * cen.max()),
            "sim3_scale": float(S.s)}


def _frame_to_show(people) -> int:
    """A frame with every participant seen by the most cameras (ties: the middle one)."""
    idx = people.association.index
    score = (idx >= 0).sum(axis=(0, 2)) + 10 * ((idx >= 0).sum(0) >= 2).all(-1)
    best = np.flatnonzero(score == score.max())
    return int(best[len(best) // 2])


def _read_frame(path: str, frame: int):
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        ok, img = False, None
        for _ in range(int(frame) + 1):  # sequential decoding: seeking is not frame-exact in every container
            ok, img = cap.read()
            if not ok:
                break
    finally:
        cap.release()
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if ok and img is not None else None


def report_figure(path, session, estimate, model, raw, people, frame: int | None = None) -> Path:
    """``report.png``: one panel per camera — a video frame with every participant's detections
    (circles) and reprojection (crosses) in that person's colour, bystanders' boxes dashed grey —
    and the 3D view (cameras, every participant's skeleton at a few frames, the floor z = 0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    C, T = session.n_cameras, session.n_frames
    t = _frame_to_show(people) if frame is None else int(frame)
    intr = [c.intrinsics for c in session.cameras]
    w_T_c = np.asarray(estimate.w_T_c[0])
    proj = projected_keypoints(session, estimate, model)                     # (C, T, H, K, 2)
    fig = plt.figure(figsize=(3.2 * C + 6, 7.5))
    grid = fig.add_gridspec(1, C + 2)
    for c in range(C):
        ax = fig.add_subplot(grid[0, c])
        img = _read_frame(raw.videos[c], raw.frames[t]) if raw.videos[c] else None
        k = intr[c]
        if img is not None:
            A = raw.image_maps[c]  # video → calibrated pixels: show the video in calibrated pixels
            h, w = img.shape[:2]
            x0, y0 = apply_affine(A, np.array([[-0.5, -0.5]]))[0]
            x1, y1 = apply_affine(A, np.array([[w - 0.5, h - 0.5]]))[0]
            ax.imshow(img, extent=(x0, x1, y1, y0))
        for h, pid in enumerate(session.people):
            col = COLOURS[h % len(COLOURS)]
            det = session.uv[c, t, h][session.conf[c, t, h] >= MIN_CONFIDENCE]
            ax.scatter(det[:, 0], det[:, 1], s=14, facecolors="none", edgecolors=col, lw=1.0)
            uv = proj[c, t, h][np.isfinite(proj[c, t, h]).all(-1)]
            ax.scatter(uv[:, 0], uv[:, 1], s=14, marker="x", color=col, lw=1.0,
                       label=f"{pid}" if c == 0 else None)
        for b in people.bystanders:
            if b["camera"] == session.camera_names[c] and t in b["frames"]:
                j = int(np.flatnonzero(people.bystander_detections[c, t])[0]) if people.bystander_detections[c, t].any() else None
                box = raw.boxes[c, t, j] if j is not None else np.asarray(b["box"])
                ax.add_patch(plt.Rectangle(box[:2], box[2] - box[0], box[3] - box[1], fill=False, ls="--",
                                           color="0.7", lw=1.0))
        ax.set_xlim(-0.5, k.width - 0.5)
        ax.set_ylim(k.height - 0.5, -0.5)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{session.camera_names[c]}, frame {int(raw.frames[t])}", fontsize=9)
        if c == 0:
            ax.legend(fontsize=7, loc="lower left", title="o detected  x ours", title_fontsize=7)
    ax3 = fig.add_subplot(grid[0, C:], projection="3d")
    joints = []
    for h, pid in enumerate(session.people):
        p = estimate.person(pid)
        J = forward_kinematics(model, p.w_T_root, p.theta, p.betas).joints
        J = np.where(p.present[:, None, None], J, np.nan)
        joints.append(J)
    draw_cameras_and_bodies(ax3, w_T_c, intr, joints, names=list(session.camera_names),
                            colours=[COLOURS[h % len(COLOURS)] for h in range(len(joints))],
                            labels=list(session.people), frames=[t])
    fig.suptitle(f"{len(session.people)} people, {C} cameras, {T} frames: detections (o) and reprojection (x)",
                 fontsize=11)
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:  # fsynced, then renamed: a killed run leaves no half picture
            fig.savefig(tmp, dpi=80)
    finally:
        plt.close(fig)
    return Path(path)
