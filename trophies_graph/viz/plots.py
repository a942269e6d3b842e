"""Matplotlib figures of estimates against ground truth (Agg backend; files, never windows)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from trophies_graph.body.model import SMPL24_PARENTS  # noqa: E402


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
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
