"""Array-level evaluation metrics, each named after the benchmark convention it follows.

Units: inputs in metres (points, camera centres), radians nowhere (angles come out in degrees),
pixels for 2-D residuals. Outputs carry their unit in the function docstring: millimetres for
body errors, metres for camera-centre errors, degrees for angles, fractions in [0, 1] for
accuracies, percent for the scale error. float64 throughout.

Shapes: T frames, J joints (or V vertices), C cameras, N samples. Poses are ``w_T_c`` 4×4
(camera → world, as everywhere in trophies_graph); only their rotation and centre are used.

Missing data: every function takes an optional boolean ``mask`` (True = evaluated). Joint
metrics accept a per-frame mask (T,) or a per-joint mask (T, J). Entries that are masked out may
hold NaN; NaN or inf in an entry the mask marks valid raises :class:`InputError`. A metric with
no valid sample is NaN. ``reduce=False`` returns the per-sample errors (NaN where not evaluated)
so that callers can pool samples over people or sequences before averaging.

Alignments are :class:`Similarity` objects mapping a predicted point ``p`` to ``s·R·p + t``
(note: scale applied to the rotated point, unlike ``gtsam.Similarity3``'s ``s·(R·p + t)``).
"""

from __future__ import annotations

import numpy as np

from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import Similarity, project_to_so3, rotation_angle_deg, umeyama, umeyama_batch

__all__ = [
    "Similarity", "umeyama", "procrustes", "align_cameras", "DEGENERATE_TOL",
    "mpjpe", "w_mpjpe", "wa_mpjpe", "w_mpjpe_se3", "pa_mpjpe", "pve", "accel_error",
    "translation_error", "rotation_error_deg", "rra", "cca", "scene_scale",
    "penetration_depths_mm", "ground_penetration", "foot_skating", "direction_error_deg",
    "scale_error_pct", "reprojection_error_stats", "rotation_angle_deg",
]

M2MM = 1000.0
#: Relative size of the second singular value of the centred camera centres below which the
#: centres count as collinear (or coincident) and :func:`align_cameras` falls back to poses.
DEGENERATE_TOL = 1e-3
_TINY_VAR = 1e-18  # m²: spread below which a point set counts as a single point (as geometry.umeyama)


# =============================================================================== input checks
def _points(x, name: str, trailing: int = 3, ndim: int | None = None) -> np.ndarray:
    """Float64 array whose last axis has ``trailing`` entries; NaN allowed (checked later)."""
    shape = (None,) * ((ndim or max(np.ndim(x), 1)) - 1) + (trailing,)
    return check_array(x, name, shape, finite=False)


def _same_shape(x, name: str, like: np.ndarray) -> np.ndarray:
    return check_array(x, name, like.shape, finite=False)


def _mask(mask, name: str, shape: tuple[int, ...], allowed: tuple[tuple[int, ...], ...] | None = None) -> np.ndarray:
    """Boolean mask of ``shape`` (None → all True); masks in ``allowed`` shapes broadcast over the rest."""
    if mask is None:
        return np.ones(shape, dtype=bool)
    m = np.asarray(mask)
    for s in (allowed or ()) + (shape,):
        if m.shape == tuple(s):
            m = check_array(m, name, s, dtype=bool)
            return np.broadcast_to(m.reshape(m.shape + (1,) * (len(shape) - m.ndim)), shape).copy()
    options = " or ".join("×".join(map(str, s)) for s in (allowed or ()) + (shape,))
    raise InputError(f"{name}: expected shape {options}, got {'×'.join(map(str, m.shape)) or 'scalar'}")


def _require_finite(a: np.ndarray, valid: np.ndarray, name: str) -> None:
    """Raise if ``a`` (valid.shape + trailing axes) is not finite where ``valid`` is True."""
    finite = np.isfinite(a).reshape(valid.shape + (-1,)).all(-1)
    bad = valid & ~finite
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"{name}: NaN or inf at index {idx}, which the mask marks valid")


def _joint_pair(pred, gt, mask, pred_name: str, gt_name: str):
    """Check pred/gt (T, J, 3) and a (T,) or (T, J) mask; return (pred, gt, mask (T, J))."""
    p = _points(pred, pred_name, 3, ndim=3)
    g = _same_shape(gt, gt_name, p)
    T, J = p.shape[:2]
    m = _mask(mask, "mask", (T, J), allowed=((T,),))
    _require_finite(p, m, pred_name)
    _require_finite(g, m, gt_name)
    return p, g, m


def _poses(x, name: str) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim not in (3, 4) or a.shape[-2:] != (4, 4):
        raise InputError(f"{name}: expected shape N×4×4 or T×C×4×4, got {'×'.join(map(str, a.shape)) or 'scalar'}")
    return check_array(a, name, a.shape, finite=False)


def _pose_pair(pred, gt, mask, pred_name="pred_w_T_c", gt_name="gt_w_T_c"):
    """Check poses (N,4,4) or (T,C,4,4) and a mask of the leading shape; return them as given."""
    p = _poses(pred, pred_name)
    g = check_array(gt, gt_name, p.shape, finite=False)
    m = _mask(mask, "mask", p.shape[:-2])
    _require_finite(p, m, pred_name)
    _require_finite(g, m, gt_name)
    return p, g, m


def _nanmean(x) -> float:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def _masked(err: np.ndarray, valid: np.ndarray, reduce: bool):
    err = np.where(valid, err, np.nan)
    return _nanmean(err) if reduce else err


# =============================================================================== alignment
def procrustes(pred, gt, mask=None) -> np.ndarray:
    """Per-frame Sim(3) Procrustes: pred (T, J, 3) aligned onto gt frame by frame (masked joints
    excluded from the fit). Frames with no valid joint come back as NaN."""
    p, g, m = _joint_pair(pred, gt, mask, "pred joints", "gt joints")
    s, R, t = umeyama_batch(p, g, m.astype(float), with_scale=True)
    return s[:, None, None] * np.einsum("tij,tkj->tki", R, np.where(m[..., None], p, 0.0)) + t[:, None]


def _degenerate(points: np.ndarray, tol: float) -> bool:
    """True when the points are coincident or collinear (relative to ``tol``)."""
    if len(points) < 3:
        return True
    sv = np.linalg.svd(points - points.mean(0), compute_uv=False)
    return bool(sv[0] ** 2 <= _TINY_VAR * len(points) or sv[1] < tol * sv[0])


def align_cameras(pred_w_T_c, gt_w_T_c, mask=None, with_scale: bool = False,
                  degenerate_tol: float = DEGENERATE_TOL) -> Similarity:
    """Alignment of predicted to ground-truth cameras (HSfM convention when ``with_scale=False``).

    Poses (N,4,4) or (T,C,4,4) (every valid camera-frame counts once; a static camera stored
    per frame therefore weighs as much as a moving one). Estimated as:

    1. Umeyama SE(3) (Sim(3) if ``with_scale``) on the camera centres when both the predicted and
       the true centres span a plane (second singular value of the centred centres ≥
       ``degenerate_tol`` × the first);
    2. otherwise (one camera, static cameras at one place, two cameras, collinear centres) from
       the camera poses: R = SO(3) projection of Σ R_gt·R_predᵀ (chordal mean; for a single
       camera exactly R_gt·R_predᵀ), s from the centres given R (1 for SE(3) or coincident
       centres), t = mean(c_gt) − s·R·mean(c_pred). For a single camera this maps the predicted
       camera pose exactly onto the true one.
    """
    p, g, m = _pose_pair(pred_w_T_c, gt_w_T_c, mask)
    p, g = p.reshape(-1, 4, 4)[m.ravel()], g.reshape(-1, 4, 4)[m.ravel()]
    if not len(p):
        raise InputError("align_cameras: the mask selects no camera")
    cp, cg = p[:, :3, 3], g[:, :3, 3]
    if not (_degenerate(cp, degenerate_tol) or _degenerate(cg, degenerate_tol)):
        return umeyama(cp, cg, with_scale=with_scale)
    R = project_to_so3(np.einsum("nij,nkj->ik", g[:, :3, :3], p[:, :3, :3]))
    mu_p, mu_g = cp.mean(0), cg.mean(0)
    s = 1.0
    if with_scale:
        var = ((cp - mu_p) ** 2).sum() / len(cp)
        if var > _TINY_VAR:
            s = float(np.einsum("ni,ni->", (cp - mu_p) @ R.T, cg - mu_g) / len(cp) / var)
    return Similarity(s, R, mu_g - s * R @ mu_p)


# =============================================================================== bodies
def mpjpe(pred, gt, mask=None, reduce: bool = True):
    """Mean per-joint position error (mm) with no alignment: mean ‖pred − gt‖ over valid joints.

    pred, gt (T, J, 3) in metres; mask (T,) or (T, J). ``reduce=False`` → (T, J) errors in mm.
    """
    p, g, m = _joint_pair(pred, gt, mask, "pred joints", "gt joints")
    return _masked(np.linalg.norm(p - g, axis=-1) * M2MM, m, reduce)


def _chunks(valid_frames: np.ndarray, chunk: int):
    idx = np.flatnonzero(valid_frames)
    return [idx[i:i + chunk] for i in range(0, len(idx), chunk)]


def _chunked_sim3(pred, gt, mask, chunk: int, align_frames: int | None, reduce: bool, name: str):
    if int(chunk) < 1:
        raise InputError(f"{name} chunk: must be ≥ 1 frame, got {chunk}")
    if align_frames is not None and int(align_frames) < 1:
        raise InputError(f"{name} align_frames: must be ≥ 1, got {align_frames}")
    p, g, m = _joint_pair(pred, gt, mask, "pred joints", "gt joints")
    out = np.full(m.shape, np.nan)
    for frames in _chunks(m.any(1), int(chunk)):
        fit = frames if align_frames is None else frames[:int(align_frames)]
        w = m[fit].ravel().astype(float)
        s, R, t = umeyama_batch(p[fit].reshape(1, -1, 3), g[fit].reshape(1, -1, 3), w[None], True)
        aligned = s[0] * p[frames] @ R[0].T + t[0]
        err = np.linalg.norm(aligned - g[frames], axis=-1) * M2MM
        out[frames] = np.where(m[frames], err, np.nan)
    return _nanmean(out) if reduce else out


def w_mpjpe(pred, gt, mask=None, chunk: int = 100, align_frames: int = 2, reduce: bool = True):
    """W-MPJPE, WHAM/TRAM convention (mm).

    World joints pred, gt (T, J, 3) are cut into chunks of ``chunk`` consecutive evaluated frames
    (frames where the mask has any joint); each predicted chunk is Sim(3)-aligned (Umeyama) on
    the joints of its first ``align_frames`` evaluated frames, and the error is the mean over
    every evaluated joint of every frame (all chunks pooled, as WHAM concatenates them).
    """
    return _chunked_sim3(pred, gt, mask, chunk, align_frames, reduce, "w_mpjpe")


def wa_mpjpe(pred, gt, mask=None, chunk: int = 100, reduce: bool = True):
    """WA-MPJPE, WHAM/TRAM convention (mm): as :func:`w_mpjpe` but each chunk is Sim(3)-aligned
    on all its evaluated joints."""
    return _chunked_sim3(pred, gt, mask, chunk, None, reduce, "wa_mpjpe")


def w_mpjpe_se3(pred, gt, alignment: Similarity, mask=None, reduce: bool = True):
    """W-MPJPE, HSfM convention (mm): predicted world joints moved by ``alignment`` (the SE(3)
    from :func:`align_cameras`, no scale, so metric-scale errors show), then mean ‖·‖."""
    if not isinstance(alignment, Similarity):
        raise InputError(f"w_mpjpe_se3 alignment: expected a Similarity, got {type(alignment).__name__}")
    p = _points(pred, "pred joints", 3, ndim=3)
    return mpjpe(alignment.apply(p), gt, mask, reduce)


def pa_mpjpe(pred, gt, mask=None, reduce: bool = True):
    """PA-MPJPE (mm): per-frame, per-person Sim(3) Procrustes of pred (T, J, 3) onto gt, then
    mean ‖·‖ over valid joints (the fit uses the valid joints of that frame only)."""
    p, g, m = _joint_pair(pred, gt, mask, "pred joints", "gt joints")
    return mpjpe(np.where(m[..., None], procrustes(p, g, m), 0.0), np.where(m[..., None], g, 0.0), m, reduce)


def pve(pred_vertices, gt_vertices, mask=None, align: str = "none", reduce: bool = True):
    """Per-vertex error PVE (mm): mean ‖pred − gt‖ over vertices (T, V, 3).

    ``align="none"``: vertices already in one frame (align them beforehand, e.g. by the root or
    the SE(3) of :func:`align_cameras`); ``"procrustes"``: per-frame Sim(3) (PA-PVE).
    """
    if align == "none":
        return mpjpe(pred_vertices, gt_vertices, mask, reduce)
    if align == "procrustes":
        return pa_mpjpe(pred_vertices, gt_vertices, mask, reduce)
    raise InputError(f"pve align: unknown {align!r}; available: none, procrustes")


def accel_error(pred, gt, mask=None, reduce: bool = True):
    """Acceleration error Accel (mm/frame²): mean ‖Δ²pred − Δ²gt‖ with the central second
    difference Δ²x_t = x_{t−1} − 2x_t + x_{t+1}, over joints valid in all three frames.

    pred, gt (T, J, 3) m; no alignment inside (pass joints in a common frame).
    ``reduce=False`` → (T, J), NaN at the first and last frame.
    """
    p, g, m = _joint_pair(pred, gt, mask, "pred joints", "gt joints")
    T = len(p)
    out = np.full(m.shape, np.nan)
    if T >= 3:
        e = np.where(m[..., None], p - g, 0.0)
        a = e[:-2] - 2 * e[1:-1] + e[2:]
        ok = m[:-2] & m[1:-1] & m[2:]
        out[1:-1] = np.where(ok, np.linalg.norm(a, axis=-1) * M2MM, np.nan)
    return _nanmean(out) if reduce else out


# =============================================================================== cameras
def translation_error(pred_w_T_c, gt_w_T_c, mask=None, with_scale: bool = False, reduce: bool = True):
    """TE (``with_scale=False``) / s-TE (``True``), metres: mean camera-centre error after the
    SE(3) / Sim(3) alignment of :func:`align_cameras` (Umeyama on centres; pose fallback when
    degenerate). Poses (N,4,4) or (T,C,4,4): moving cameras count over all camera-frames."""
    p, g, m = _pose_pair(pred_w_T_c, gt_w_T_c, mask)
    if not m.any():
        return float("nan") if reduce else np.full(m.shape, np.nan)
    A = align_cameras(p, g, m, with_scale=with_scale)
    err = np.linalg.norm(A.apply(np.where(m[..., None], p[..., :3, 3], 0.0)) - g[..., :3, 3], axis=-1)
    return _masked(err, m, reduce)


def rotation_error_deg(pred_w_T_c, gt_w_T_c, mask=None, alignment: Similarity | None = None, reduce: bool = True):
    """Camera rotation error (deg): mean geodesic angle between A.R·R_pred and R_gt over valid
    camera-frames, A = ``alignment`` or, by default, the HSfM SE(3) of :func:`align_cameras`."""
    p, g, m = _pose_pair(pred_w_T_c, gt_w_T_c, mask)
    if not m.any():
        return float("nan") if reduce else np.full(m.shape, np.nan)
    A = align_cameras(p, g, m) if alignment is None else alignment
    Rp = np.where(m[..., None, None], p[..., :3, :3], np.eye(3))
    return _masked(rotation_angle_deg(A.R @ Rp, g[..., :3, :3]), m, reduce)


def rra(pred_w_T_c, gt_w_T_c, tau_deg: float, mask=None) -> float:
    """RRA@τ: fraction of camera pairs (i < j) whose relative-rotation error
    ∠(R_pred,iᵀR_pred,j, R_gt,iᵀR_gt,j) ≤ ``tau_deg``. Independent of either world frame.

    Poses (C,4,4) for one set of cameras, or (T,C,4,4): pairs are formed within each frame, the
    fraction is computed per frame (over pairs valid in it) and averaged over frames having a
    valid pair (static cameras thus give the plain pair fraction). NaN when no pair exists.
    """
    p, g, m = _pose_pair(pred_w_T_c, gt_w_T_c, mask)
    if p.ndim == 3:
        p, g, m = p[None], g[None], m[None]
    C = p.shape[1]
    if C < 2:
        return float("nan")
    i, j = np.triu_indices(C, 1)
    Rp = np.where(m[..., None, None], p[..., :3, :3], np.eye(3))
    Rg = np.where(m[..., None, None], g[..., :3, :3], np.eye(3))
    rel_p = np.swapaxes(Rp[:, i], -1, -2) @ Rp[:, j]
    rel_g = np.swapaxes(Rg[:, i], -1, -2) @ Rg[:, j]
    ok = (rotation_angle_deg(rel_p, rel_g) <= float(tau_deg))
    valid = m[:, i] & m[:, j]
    n = valid.sum(1)
    has = n > 0
    if not has.any():
        return float("nan")
    return float(((ok & valid).sum(1)[has] / n[has]).mean())


def scene_scale(gt_centres, mask=None) -> float:
    """Scene scale (m) used by CCA: largest distance of a (valid) ground-truth camera centre
    (N,3) from their mean."""
    c = _points(gt_centres, "gt camera centres", 3, ndim=2)
    m = _mask(mask, "mask", (len(c),))
    _require_finite(c, m, "gt camera centres")
    c = c[m]
    if not len(c):
        return float("nan")
    return float(np.linalg.norm(c - c.mean(0), axis=-1).max())


def cca(pred_w_T_c, gt_w_T_c, tau_pct: float, mask=None, with_scale: bool = False) -> float:
    """CCA@τ (``with_scale=False``, SE(3)) / s-CCA@τ (Sim(3)): fraction of valid camera-frames
    whose centre error after :func:`align_cameras` is < ``tau_pct`` % of :func:`scene_scale` of
    the true centres (all valid camera-frames). NaN if the scene scale is 0 (a single place)."""
    p, g, m = _pose_pair(pred_w_T_c, gt_w_T_c, mask)
    if not m.any():
        return float("nan")
    scale = scene_scale(g[..., :3, 3].reshape(-1, 3), m.ravel())
    if not scale > np.sqrt(_TINY_VAR):
        return float("nan")
    err = translation_error(p, g, m, with_scale=with_scale, reduce=False)
    return float((err[m] < float(tau_pct) / 100.0 * scale).mean())


# =============================================================================== physics
def _plane(floor, name="floor") -> tuple[np.ndarray, float]:
    pl = check_array(floor, name, (4,))
    norm = np.linalg.norm(pl[:3])
    if norm < 1e-12:
        raise InputError(f"{name}: normal (first three entries) must be non-zero")
    return pl[:3] / norm, float(pl[3] / norm)


def penetration_depths_mm(points, floor, mask=None) -> np.ndarray:
    """Depth (mm) of points (..., 3) below the plane ``floor`` = [n, d] (n·x + d = 0, n towards
    the free side, any length): max(0, −(n̂·x + d̂))·1000; NaN where ``mask`` (...) is False."""
    x = _points(points, "points")
    n, d = _plane(floor)
    m = _mask(mask, "mask", x.shape[:-1])
    _require_finite(x, m, "points")
    depth = np.maximum(0.0, -(np.where(m[..., None], x, 0.0) @ n + d)) * M2MM
    return np.where(m, depth, np.nan)


def ground_penetration(points, floor, mask=None) -> dict:
    """Ground penetration of contact points: ``{"mean_mm", "p95_mm"}`` over the valid points'
    depths from :func:`penetration_depths_mm` (points above the floor count as 0 mm;
    p95 = numpy linear-interpolation percentile). NaN without valid points."""
    dep = penetration_depths_mm(points, floor, mask)
    dep = dep[np.isfinite(dep)]
    if not dep.size:
        return {"mean_mm": float("nan"), "p95_mm": float("nan")}
    return {"mean_mm": float(dep.mean()), "p95_mm": float(np.percentile(dep, 95))}


def foot_skating(joints, contact, mask=None, up=(0.0, 0.0, 1.0), reduce: bool = True):
    """Foot skating during contact (mm/frame): mean horizontal displacement ‖(I − uuᵀ)(x_{t+1} −
    x_t)‖ of a joint between consecutive frames t, t+1 in which ``contact`` (T, J) says it is in
    contact (and ``mask`` says it is valid) in both. joints (T, J, 3) m; ``up`` the floor normal.
    ``reduce=False`` → (T−1, J)."""
    x = _points(joints, "joints", 3, ndim=3)
    T, J = x.shape[:2]
    c = check_array(contact, "contact", (T, J), dtype=bool)
    m = _mask(mask, "mask", (T, J), allowed=((T,),))
    u = check_array(up, "up", (3,))
    if np.linalg.norm(u) < 1e-12:
        raise InputError("up: must be non-zero")
    u = u / np.linalg.norm(u)
    v = c & m
    _require_finite(x, v, "joints")
    ok = v[:-1] & v[1:]
    x0 = np.where(v[..., None], x, 0.0)
    dx = x0[1:] - x0[:-1]
    horiz = dx - (dx @ u)[..., None] * u
    return _masked(np.linalg.norm(horiz, axis=-1) * M2MM, ok, reduce)


def direction_error_deg(pred, gt, rotation=None):
    """Angle (deg) between directions (3,) or (N,3), e.g. gravity or floor normals; ``pred`` is
    first rotated by ``rotation`` (3×3, e.g. ``align_cameras(...).R``) into the true frame.
    Lengths are irrelevant; zero vectors raise."""
    p = _points(pred, "pred direction")
    g = _same_shape(gt, "gt direction", p)
    for a, name in ((p, "pred direction"), (g, "gt direction")):
        _require_finite(a, np.ones(a.shape[:-1], dtype=bool), name)
        if (np.linalg.norm(a, axis=-1) < 1e-12).any():
            raise InputError(f"{name}: zero vector has no direction")
    if rotation is not None:
        p = p @ check_array(rotation, "rotation", (3, 3)).T
    ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(p, g), axis=-1), np.einsum("...i,...i", p, g)))
    return float(ang) if ang.ndim == 0 else ang


def scale_error_pct(pred_points, gt_points, mask=None) -> float:
    """Metric scale error (%): |1/s − 1|·100, s the scale of the Umeyama Sim(3) aligning predicted
    points (..., 3) onto true ones (camera centres, or joints when there are no cameras), so a
    prediction 20 % too big scores 20. For cameras with the HSfM pose fallback use
    ``scale_pct(align_cameras(..., with_scale=True).s)``."""
    p = _points(pred_points, "pred points")
    g = _same_shape(gt_points, "gt points", p)
    m = _mask(mask, "mask", p.shape[:-1])
    if not m.any():
        return float("nan")
    A = umeyama(p.reshape(-1, 3), g.reshape(-1, 3), m.ravel().astype(float), with_scale=True)
    return scale_pct(A.s)


def scale_pct(s: float) -> float:
    """|1/s − 1|·100 for the scale s of an alignment predicted → true: how much too big (or
    small) the prediction is, in %."""
    return abs(1.0 / s - 1.0) * 100.0


# =============================================================================== 2-D
def reprojection_error_stats(uv, uv_pred, mask=None) -> dict:
    """Reprojection error statistics (px) of ‖uv − uv_pred‖ for uv, uv_pred (..., 2):
    ``{"median_px", "mean_px", "p95_px", "n"}`` over entries valid in ``mask`` (...) whose uv and
    uv_pred are both finite (NaN marks a missing detection or a point behind the camera)."""
    a = _points(uv, "uv", 2)
    b = _same_shape(uv_pred, "uv_pred", a)
    m = _mask(mask, "mask", a.shape[:-1])
    m = m & np.isfinite(a).all(-1) & np.isfinite(b).all(-1)
    r = np.linalg.norm(a[m] - b[m], axis=-1)
    if not r.size:
        nan = float("nan")
        return {"median_px": nan, "mean_px": nan, "p95_px": nan, "n": 0}
    return {"median_px": float(np.median(r)), "mean_px": float(r.mean()),
            "p95_px": float(np.percentile(r, 95)), "n": int(r.size)}
