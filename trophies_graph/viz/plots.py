"""Matplotlib figures of estimates against ground truth (Agg backend; files, never windows)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from trophies_graph.body.model import SMPL24_PARENTS  # noqa: E402


def _save(fig, path) -> Path:
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _skeleton(ax, joints, color, lw=1.5, alpha=1.0):
    for j in range(1, len(joints)):
        p = SMPL24_PARENTS[j]
        ax.plot(*zip(joints[j], joints[p]), color=color, lw=lw, alpha=alpha)


def trajectories_and_errors(estimates: dict, truth, path, title: str = "") -> Path:
    """Top view of the cameras and root trajectories, a 3D view of one frame, and the per-frame
    joint error (mm, after the HSfM SE(3) camera alignment) of each estimate in ``estimates``."""
    from trophies_graph.metrics import align_cameras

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


def _frustum(ax, w_T_c, intr, depth=0.5, color="k"):
    """Draw a camera as a small pyramid (apex at the centre, base at ``depth`` m)."""
    w, h = intr.width, intr.height
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=float)
    rays = np.column_stack([(corners[:, 0] - intr.cx) / intr.fx, (corners[:, 1] - intr.cy) / intr.fy, np.ones(4)])
    pts = (rays * depth) @ w_T_c[:3, :3].T + w_T_c[:3, 3]
    c = w_T_c[:3, 3]
    for p in pts:
        ax.plot(*zip(c, p), color=color, lw=0.8)
    loop = np.vstack([pts, pts[:1]])
    ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], color=color, lw=0.8)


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
