"""Matplotlib figures of estimates, against ground truth or on real data (Agg backend; files, never windows)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from trophies_graph.body.model import SMPL24_PARENTS  # noqa: E402
from trophies_graph.errors import InputError, check_array  # noqa: E402
from trophies_graph.estimate import Estimate
from trophies_graph.evaluate import evaluate
from trophies_graph.metrics import align_cameras
from trophies_graph.storage import atomic_path


def _save(fig, path, rect=None) -> Path:
    fig.tight_layout(rect=rect)
    path = Path(path)
    with atomic_path(path) as tmp:  # an interrupted write leaves no half picture
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return path


def _skeleton(ax, joints, color, lw=1.5, alpha=1.0):
    for j in range(1, len(joints)):
        p = SMPL24_PARENTS[j]
        ax.plot(*zip(joints[j], joints[p]), color=color, lw=lw, alpha=alpha)


def trajectories_and_errors(estimates: dict, truth, path, title: str = "") -> Path:
    """Top view of the cameras and root trajectories, a 3D view of one frame, and the per-frame
    joint error (mm, after the HSfM SE(3) camera alignment) of each estimate in ``estimates``."""
    colors = {"init": "tab:orange", "per_frame": "tab:red", "full": "tab:blue"}
    fig = plt.figure(figsize=(15, 5))
    ax_top = fig.add_subplot(1, 3, 1)
    ax3 = fig.add_subplot(1, 3, 2, projection="3d")
    ax_err = fig.add_subplot(1, 3, 3)
    gt_c = truth.w_T_c[0, :, :3, 3]
    ax_top.scatter(gt_c[:, 0], gt_c[:, 1], marker="^", s=80, color="k", label="cameras (truth)")
    t_show = truth.n_frames // 2
    for p in truth.people:
        ax_top.plot(p.joints[:, 0, 0], p.joints[:, 0, 1], "k-", lw=2, label="pelvis (truth)")
        _skeleton(ax3, p.joints[t_show], "k", lw=2.5)
    for name, est in estimates.items():
        align = align_cameras(est.w_T_c, truth.w_T_c)
        c = colors.get(name, None)
        cams = align.apply(est.w_T_c[0, :, :3, 3])
        ax_top.scatter(cams[:, 0], cams[:, 1], marker="x", s=60, color=c)
        for p, g in zip(est.people, truth.people):
            J = align.apply(p.joints.reshape(-1, 3)).reshape(p.joints.shape)
            ax_top.plot(J[:, 0, 0], J[:, 0, 1], "-", color=c, lw=1, label=f"pelvis ({name})")
            _skeleton(ax3, J[t_show], c, lw=1.2, alpha=0.8)
            err = np.linalg.norm(J - g.joints, axis=-1).mean(axis=1) * 1000
            ax_err.plot(err, color=c, label=f"{name}: mean {err.mean():.1f} mm")
    ax_top.set_aspect("equal")
    ax_top.set_title("top view (m)")
    ax_top.legend(fontsize=7)
    ax3.set_title(f"frame {t_show}: truth (black) and estimates")
    centre = truth.people[0].joints[t_show, 0]
    ax3.set_xlim(centre[0] - 1, centre[0] + 1)
    ax3.set_ylim(centre[1] - 1, centre[1] + 1)
    ax3.set_zlim(0, 2)
    ax_err.set_xlabel("frame")
    ax_err.set_ylabel("mean joint error (mm), SE(3) camera alignment")
    ax_err.set_yscale("log")
    ax_err.legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def _frustum(ax, w_T_c, intr, depth=0.5, color="k", lw=0.8, label=None):
    """Draw a camera as a small pyramid (apex at the centre, base at ``depth`` m); ``intr`` None:
    a nominal 53° × 41° field of view."""
    if intr is None:
        rays = np.array([[-0.5, -0.375, 1], [0.5, -0.375, 1], [0.5, 0.375, 1], [-0.5, 0.375, 1]])
    else:
        w, h = intr.width, intr.height
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=float)
        rays = np.column_stack([(corners[:, 0] - intr.cx) / intr.fx, (corners[:, 1] - intr.cy) / intr.fy, np.ones(4)])
    pts = (rays * depth) @ w_T_c[:3, :3].T + w_T_c[:3, 3]
    c = w_T_c[:3, 3]
    for p in pts:
        ax.plot(*zip(c, p), color=color, lw=lw)
    loop = np.vstack([pts, pts[:1]])
    ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], color=color, lw=lw, label=label)


def scene_figure(scene, path, frames=None, title: str = "") -> Path:
    """A synthetic scene as a person sees it: cameras (frusta), floor grid and scene points,
    each person's path and skeleton at a few frames (world frame, metres, z up)."""
    truth, session = scene.truth, scene.session
    T = truth.n_frames
    frames = list(range(0, T, max(1, T // 6))) if frames is None else frames
    fig = plt.figure(figsize=(11, 8))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    pts = scene.extras.get("scene_points")
    if pts is not None:
        near = np.abs(pts[:, :2]).max(axis=1) < 5.5
        ax.scatter(pts[near, 0], pts[near, 1], pts[near, 2], s=1, color="0.6", alpha=0.5)
    g = np.linspace(-5, 5, 11)
    for v in g:
        ax.plot([v, v], [-5, 5], [0, 0], color="0.85", lw=0.6)
        ax.plot([-5, 5], [v, v], [0, 0], color="0.85", lw=0.6)
    colors = plt.cm.tab10.colors
    for h, p in enumerate(truth.people):
        col = colors[h % 10]
        ax.plot(p.joints[:, 0, 0], p.joints[:, 0, 1], np.zeros(T), color=col, lw=1, alpha=0.7)
        for t in frames:
            _skeleton(ax, p.joints[t], col, lw=1.6)
    for i, cam in enumerate(session.cameras):
        poses = truth.w_T_c[:, i] if not cam.static else truth.w_T_c[:1, i]
        for pose in poses[:: max(1, len(poses) // 8)]:
            _frustum(ax, pose, cam.intrinsics, color="k")
        ax.text(*poses[0][:3, 3], f" {cam.name}", fontsize=8)
    ax.set_xlim(-5, 5)
    ax.set_ylim(-5, 5)
    ax.set_zlim(0, 4)
    ax.set_box_aspect((10, 10, 4))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(28, -60)
    ax.set_title(title or f"{scene.preset}, seed {scene.seed}: cameras, people (every {max(1, T // 6)} frames), floor")
    return _save(fig, path)


# ============================================================================ reconstructions
def _plane_grid(ax, plane, centre, half, color, lw=0.6, n=9, label=None, fill=None):
    """Draw the plane n·x + d = 0 as a grid of 2·``half`` m (a number, or (along u, along v) with
    u the in-plane direction nearest x) around the foot of ``centre``, filled with ``fill`` (a
    colour, translucent) if given; returns the (4, 3) corners."""
    pl = np.asarray(plane, dtype=float)
    nrm = pl[:3] / np.linalg.norm(pl[:3])
    d = pl[3] / np.linalg.norm(pl[:3])
    c = np.asarray(centre, dtype=float)
    p0 = c - (nrm @ c + d) * nrm
    e = np.eye(3)[np.argmin(np.abs(nrm))]
    u = e - (e @ nrm) * nrm
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    hu, hv = np.broadcast_to(np.asarray(half, dtype=float), (2,))
    quad = p0 + np.array([hu * u + hv * v, hu * u - hv * v, -hu * u - hv * v, -hu * u + hv * v])
    if fill is not None:
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        ax.add_collection3d(Poly3DCollection([quad], facecolor=fill, edgecolor="none", alpha=0.25))
    for d1, h1, d2, h2 in ((u, hu, v, hv), (v, hv, u, hu)):
        for k, a in enumerate(np.linspace(-h1, h1, max(2, int(round(n * h1 / max(hu, hv)))))):
            seg = p0 + a * d1 + np.outer([-h2, h2], d2)
            ax.plot(*seg.T, color=color, lw=lw, label=label if k == 0 and d1 is u else None)
    return quad


def _equal_box(ax, points, margin=0.3):
    """Axis limits around ``points`` (N, 3) with equal metres on every axis."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    lo, hi = p.min(0) - margin, p.max(0) + margin
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")


def _frames(present, frames, n=5) -> list[int]:
    if frames is not None:
        return [int(t) for t in frames]
    idx = np.flatnonzero(present)
    return [int(t) for t in idx[np.linspace(0, len(idx) - 1, min(n, len(idx))).round().astype(int)]] if len(idx) else []


@dataclass
class ImageOverlay:
    """One camera's picture for :func:`reconstruction_figure`, all in that picture's pixels:
    ``image`` (h, w, 3) RGB or None (then ``size`` (w, h)), ``detections`` and ``reprojected``
    (K, 2) (NaN = none), ``skeleton`` (24, 2) the estimate's SMPL-24 joints projected, or None."""

    image: np.ndarray | None
    detections: np.ndarray
    reprojected: np.ndarray
    skeleton: np.ndarray | None = None
    camera: str = ""
    frame: int = 0
    size: tuple[int, int] | None = None


def _overlay_panel(ax, ov: ImageOverlay):
    if ov.image is not None:
        ax.imshow(ov.image)
        h, w = ov.image.shape[:2]
    else:
        w, h = ov.size
    det, rep = np.asarray(ov.detections, float), np.asarray(ov.reprojected, float)
    both = np.isfinite(det).all(1) & np.isfinite(rep).all(1)
    if ov.skeleton is not None:
        sk = np.asarray(ov.skeleton, float)
        for j in range(1, len(sk)):
            seg = sk[[j, SMPL24_PARENTS[j]]]
            if np.isfinite(seg).all():
                ax.plot(seg[:, 0], seg[:, 1], color="cyan", lw=1.2, alpha=0.8)
    for a, b in zip(det[both], rep[both]):
        ax.plot([a[0], b[0]], [a[1], b[1]], color="yellow", lw=1.0)
    ax.scatter(det[:, 0], det[:, 1], s=28, facecolors="none", edgecolors="lime", lw=1.3, label="detections")
    ax.scatter(rep[:, 0], rep[:, 1], s=28, marker="x", color="red", lw=1.3, label="our reprojection")
    err = np.linalg.norm(det[both] - rep[both], axis=1)
    med = f", median {np.median(err):.1f} px" if len(err) else ""
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_title(f"{ov.camera}, frame {ov.frame}: {both.sum()} keypoints{med}", fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_xticks([])
    ax.set_yticks([])


def reconstruction_figure(path, w_T_c, intrinsics, joints, *, names=None, frames=None,
                          floor=(0.0, 0.0, 1.0, 0.0), overlay: ImageOverlay | None = None,
                          title: str = "") -> Path:
    """One reconstruction in its world (z up): static cameras ``w_T_c`` (C, 4, 4) as frusta, the
    body ``joints`` (T, 24, 3) at ``frames`` (default 5 spread frames) with the pelvis path, the
    floor plane ``floor`` [n, d] (None: none); beside it, if given, one camera's ``overlay``."""
    w_T_c = check_array(w_T_c, "w_T_c (C×4×4)", (None, 4, 4))
    J = check_array(joints, "joints (T×J×3 m)", (None, len(SMPL24_PARENTS), 3), finite=False)
    if len(intrinsics) != len(w_T_c):
        raise InputError(f"intrinsics: {len(intrinsics)} for {len(w_T_c)} cameras")
    names = names or [f"cam{i}" for i in range(len(w_T_c))]
    frames = _frames(np.isfinite(J).all((1, 2)), frames)
    fig = plt.figure(figsize=(16, 8) if overlay is not None else (10, 8))
    grid = fig.add_gridspec(1, 2, width_ratios=(1.7, 1)) if overlay is not None else fig.add_gridspec(1, 1)
    ax = fig.add_subplot(grid[0, 0], projection="3d")
    centres = w_T_c[:, :3, 3]
    box = [centres, J.reshape(-1, 3)]
    if floor is not None:
        mid = 0.5 * (centres.min(0) + centres.max(0))
        half = 0.5 * np.ptp(centres[:, :2], axis=0) + 0.3
        box.append(_plane_grid(ax, floor, mid, half, "0.45", lw=0.5, label="floor", fill="tan"))
    ax.grid(False)
    for i, (T, k) in enumerate(zip(w_T_c, intrinsics)):
        _frustum(ax, T, k, depth=0.6, color="k", lw=1.0)
        ax.text(*T[:3, 3], f" {names[i]}", fontsize=9)
    ax.plot(*J[:, 0].T, color="tab:red", lw=2.5, label="pelvis path")
    cmap = plt.cm.viridis
    for n, t in enumerate(frames):
        col = cmap(n / max(1, len(frames) - 1))
        _skeleton(ax, J[t], col, lw=1.8)
        ax.plot([], [], color=col, label=f"body, frame {t}")
    _equal_box(ax, np.vstack(box), margin=0.05)
    ax.view_init(30, -70)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("cameras, floor and body (world, z up, m)", fontsize=10)
    if overlay is not None:
        _overlay_panel(fig.add_subplot(grid[0, 1]), overlay)
    fig.suptitle(title)
    return _save(fig, path)


# ============================================================================ before / after
@dataclass
class Aligned:
    """An estimate in the truth's world (the HSfM SE(3) of its cameras, as ``evaluate`` uses):
    ``w_T_c`` (T, C, 4, 4) in the truth's camera order, ``joints`` {truth person id: (T, J, 3)},
    ``floor`` (4,) or None, ``alignment`` the :class:`~trophies_graph.metrics.Similarity`."""

    w_T_c: np.ndarray
    joints: dict
    floor: np.ndarray | None
    alignment: object


def align_to_truth(estimate, truth, what: str = "estimate") -> Aligned:
    """``estimate`` moved into ``truth``'s world by the SE(3) of its cameras (matched by name;
    both must have the same camera names and frame count, else :class:`InputError`)."""
    if not isinstance(estimate, Estimate) or not isinstance(truth, Estimate):
        raise InputError(f"{what} and truth: expected trophies_graph.estimate.Estimate objects")
    if set(estimate.camera_names) != set(truth.camera_names) or len(estimate.camera_names) != len(truth.camera_names):
        raise InputError(f"{what}: cameras {list(estimate.camera_names)}, truth has {list(truth.camera_names)}; "
                         "the alignment matches cameras by name")
    if estimate.n_frames != truth.n_frames:
        raise InputError(f"{what}: {estimate.n_frames} frames, truth has {truth.n_frames}")
    order = [estimate.camera_names.index(n) for n in truth.camera_names]
    P = estimate.w_T_c[:, order]
    A = align_cameras(P, truth.w_T_c)
    ids = {p.person_id for p in truth.people}
    joints = {p.person_id: A.apply(p.joints) for p in estimate.people if p.person_id in ids}
    floor = None if estimate.floor is None else A.apply_plane(estimate.floor)
    return Aligned(A.apply_poses(P), joints, floor, A)


def _cameras(ax, w_T_c, static, intrinsics, frames, color, lw, label):
    for i in range(w_T_c.shape[1]):
        k = None if intrinsics is None else intrinsics[i]
        poses = w_T_c[:1, i] if static[i] else w_T_c[frames, i]
        if not static[i]:
            ax.plot(*w_T_c[:, i, :3, 3].T, color=color, lw=0.6)
        for pose in poses:
            _frustum(ax, pose, k, depth=0.5, color=color, lw=lw, label=label)
            label = None


def _bodies(ax, truth, est, al, frames, col):
    for p in truth.people:
        for t in frames:
            if p.present[t]:
                _skeleton(ax, p.joints[t], "0.55", lw=2.4)
        J = al.joints.get(p.person_id)
        if J is not None:
            present = est.person(p.person_id).present
            for t in frames:
                if present[t]:
                    _skeleton(ax, J[t], col, lw=1.4)


def before_after_figure(initial, final, truth, path, frames=None, intrinsics=None, title: str = "") -> Path:
    """``initial`` (front-ends + closed-form alignment) and ``final`` (optimised) Estimates side by
    side, each moved into ``truth``'s world by the SE(3) of its cameras (:func:`align_to_truth`).
    Top: the scene (cameras, bodies at ``frames`` — default 5 spread frames —, estimated floor);
    bottom: a close-up of the bodies and floors; truth in grey. Titles: W-MPJPE, SE(3) W-MPJPE
    and scale error of :func:`trophies_graph.evaluate.evaluate`. ``intrinsics``: C Intrinsics
    for the frusta (None: nominal)."""
    panels = [("initial", initial, "tab:orange"), ("final", final, "tab:blue")]
    aligned = [align_to_truth(e, truth, name) for name, e, _ in panels]
    if intrinsics is not None and len(intrinsics) != len(truth.camera_names):
        raise InputError(f"intrinsics: {len(intrinsics)} for {len(truth.camera_names)} cameras")
    present = np.any([p.present for p in truth.people], axis=0) if truth.people else np.ones(truth.n_frames, bool)
    frames = _frames(present, frames)
    if not frames or not all(0 <= t < truth.n_frames for t in frames):
        raise InputError(f"frames: one or more indices in 0..{truth.n_frames - 1}, got {frames}")
    static = np.asarray(truth.camera_static, bool)
    cams = truth.w_T_c[..., :3, 3].reshape(-1, 3)
    gt_j = [p.joints[[t for t in frames if p.present[t]]].reshape(-1, 3) for p in truth.people]
    est_j = [J[frames].reshape(-1, 3) for a in aligned for J in a.joints.values()]
    scene = np.vstack([cams, *gt_j, *est_j, *(a.w_T_c[..., :3, 3].reshape(-1, 3) for a in aligned)])
    body = np.vstack([*gt_j, *est_j]) if gt_j or est_j else cams
    centre = np.nanmean(body, axis=0)
    half = 0.5 * np.ptp(cams[:, :2], axis=0).max() + 0.5
    near = 0.5 * np.ptp(body[np.isfinite(body).all(1)], axis=0)[:2].max() + 0.4
    fig = plt.figure(figsize=(16, 14))
    for k, ((name, est, col), al) in enumerate(zip(panels, aligned)):
        m = evaluate(est, truth)
        for row, (ext, box) in enumerate(((half, scene), (near, body))):
            ax = fig.add_subplot(2, 2, 2 * row + k + 1, projection="3d")
            floors = []
            if truth.floor is not None:
                floors.append(_plane_grid(ax, truth.floor, centre, ext, "0.6", lw=0.6, label="floor (truth)",
                                          fill="0.75"))
            if al.floor is not None:
                floors.append(_plane_grid(ax, al.floor, centre, ext, col, lw=0.6, n=7, label=f"floor ({name})"))
            if row == 0:
                _cameras(ax, truth.w_T_c, static, intrinsics, frames, "0.55", 1.6, "cameras (truth)")
                _cameras(ax, al.w_T_c, static, intrinsics, frames, col, 1.0, f"cameras ({name})")
            _bodies(ax, truth, est, al, frames, col)
            ax.plot([], [], color="0.55", lw=2.4, label="bodies (truth)")
            ax.plot([], [], color=col, lw=1.4, label=f"bodies ({name})")
            ax.grid(False)
            _equal_box(ax, np.vstack([box, *floors]) if row else box, margin=0.1 if row else 0.3)
            ax.view_init(26, -60)
            ax.legend(fontsize=7, loc="upper left")
            if row == 0:
                note = "" if al.floor is not None else ", no floor estimated"
                ax.set_title(f"{name}: W-MPJPE {m['w_mpjpe_mm']:.1f} mm, SE(3) W-MPJPE "
                             f"{m['w_mpjpe_se3_mm']:.1f} mm, scale error {m['scale_err_pct']:.1f} %{note}", fontsize=10)
            else:
                ax.set_title(f"{name}, close-up: bodies at frames {', '.join(map(str, frames))} and floors",
                             fontsize=10)
    fig.suptitle(title or "before and after optimisation: each estimate SE(3)-aligned to the truth (grey) "
                          "by its cameras")
    return _save(fig, path, rect=(0, 0, 1, 0.97))


# ============================================================================ several people
def draw_cameras_and_bodies(ax, w_T_c, intrinsics, joints, *, names=None, colours=None, labels=None, frames=None,
                            floor: bool = True) -> None:
    """On a 3D axis (world, z up, m): static cameras ``w_T_c`` (C, 4, 4) as frusta, and for each
    person i of ``joints`` (list of (T, 24, 3), NaN where absent) its pelvis path and skeleton at
    ``frames`` (default 3 spread frames where present) in ``colours[i]``; the floor z = 0."""
    w_T_c = check_array(w_T_c, "w_T_c (C×4×4)", (None, 4, 4))
    names = names or [f"cam{i}" for i in range(len(w_T_c))]
    colours = colours or [f"C{i}" for i in range(len(joints))]
    labels = labels or [f"person {i}" for i in range(len(joints))]
    box = [w_T_c[:, :3, 3]]
    for i, (T, k) in enumerate(zip(w_T_c, intrinsics)):
        _frustum(ax, T, k, depth=0.5, color="k", lw=0.8)
        ax.text(*T[:3, 3], f" {names[i]}", fontsize=8)
    for J, col, lab in zip(joints, colours, labels):
        J = np.asarray(J, dtype=float)
        present = np.isfinite(J).all((1, 2))
        if not present.any():
            continue
        ax.plot(*J[:, 0].T, color=col, lw=1.5, alpha=0.7)
        for t in _frames(present, [f for f in (frames or []) if present[f]] or None, n=3):
            _skeleton(ax, J[t], col, lw=1.6)
        ax.plot([], [], color=col, label=lab)
        box.append(J[present].reshape(-1, 3))
    pts = np.vstack(box)
    if floor:
        mid = 0.5 * (pts.min(0) + pts.max(0))
        half = 0.5 * np.ptp(pts[:, :2], axis=0) + 0.2
        box.append(_plane_grid(ax, (0.0, 0.0, 1.0, 0.0), mid, half, "0.6", lw=0.4))
    _equal_box(ax, np.vstack(box), margin=0.05)
    ax.grid(False)
    ax.view_init(30, -70)
    ax.legend(fontsize=8, loc="upper left")
