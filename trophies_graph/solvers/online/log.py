"""The stream's record: every frame's measurements since the first one, and what was returned.

Plain numpy, so that a checkpoint is the log itself (iSAM2's state depends on the whole sequence
of updates; resuming replays it). Frames are the stream's frame indices t ≥ ``first``; row
n = t − first. Shapes: C cameras, H people, K keypoints, J joints. Besides the keypoints each row
holds the frame's checked cues (:class:`~trophies_graph.solvers.online.cues.FrameCues`: the
body regressor's views, contact probabilities, IMU gravity, depth views); :meth:`StreamLog.session`
turns rows of the log into a :class:`~trophies_graph.session.Session` for the batch solves of
the warm-up, of a person's entry and of ``finalize(batch=True)``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from trophies_graph.body.model import N_THETA
from trophies_graph.graph.world import mean_gravity
from trophies_graph.session import Session
from trophies_graph.session.records import BODY_ARRAYS, BodyInit
from trophies_graph.solvers.online.config import MIN_VIEW_KEYPOINTS, FrameEstimate
from trophies_graph.solvers.online.cues import BODY_TAILS, DepthView, FrameCues


def good_people(conf) -> np.ndarray:
    """(H,) bool from conf (C,H,K): ≥ 2 views with ≥ ``MIN_VIEW_KEYPOINTS`` detected keypoints."""
    return ((np.asarray(conf) > 0).sum(-1) >= MIN_VIEW_KEYPOINTS).sum(0) >= 2


def triangulable_people(conf) -> np.ndarray:
    """(H,) bool from conf (C,H,K): ≥ ``MIN_VIEW_KEYPOINTS`` keypoints each detected in ≥ 2 views
    (what the initialisation needs to triangulate a body in a frame)."""
    return ((np.asarray(conf) > 0).sum(0) >= 2).sum(-1) >= MIN_VIEW_KEYPOINTS


class StreamLog:
    """Measurements (uv (C,H,K,2) px, conf (C,H,K), the checked cues; moving cameras (``C`` given)
    also their streamed trajectory poses slam (C,4,4), NaN = tracking lost) of every frame since
    the first, which people were seen well in each, and the per-frame history of returned estimates."""

    def __init__(self, H: int, J: int, C: int | None = None):
        self.H, self.J, self.C = H, J, C
        self.first: int | None = None
        self.last = -1
        self.uv, self.conf, self.good, self.cues = [], [], [], []
        self.slam = []                      # moving cameras: per row (C,4,4)
        self.depth: list[DepthView] = []    # every depth view, in arrival order
        self.root, self.theta, self.joints, self.present = [], [], [], []

    # ------------------------------------------------------------------ measurements
    def append(self, t: int, uv, conf, cues: FrameCues | None = None, slam=None) -> None:
        cues = cues or FrameCues()
        self.last = t
        self.uv.append(uv)
        self.conf.append(conf)
        self.good.append(good_people(conf))
        self.cues.append(cues)
        self.depth.extend(cues.depth)
        if self.C is not None:
            self.slam.append(np.full((self.C, 4, 4), np.nan) if slam is None else slam)

    def cue(self, t: int) -> FrameCues:
        return self.cues[t - self.first]

    def gravity_rows(self, rows: slice) -> np.ndarray:
        """(n,C,3) the IMU gravity readings of log rows ``rows`` (NaN rows: none)."""
        return np.stack([c.gravity if c.gravity is not None else np.full((self.C, 3), np.nan)
                         for c in self.cues[rows]])

    def __len__(self) -> int:
        return len(self.uv)

    def row(self, t: int) -> int:
        return t - self.first

    def meas(self, t: int, h: int):
        """Person h's (uv (C,K,2), conf (C,K)) of frame t."""
        n = t - self.first
        return self.uv[n][:, h], self.conf[n][:, h]

    def window(self, rows: slice, people) -> tuple[np.ndarray, np.ndarray]:
        """(uv (C,L,P,K,2), conf (C,L,P,K)) of the log rows ``rows`` for the person indices ``people``."""
        uv = np.stack(self.uv[rows], axis=1)[:, :, people]
        conf = np.stack(self.conf[rows], axis=1)[:, :, people]
        return uv, conf

    def seen(self, h: int, t: int) -> bool:
        return bool((self.conf[t - self.first][:, h] > 0).any())

    def frame_count(self) -> int:
        return 0 if self.first is None else self.last - self.first + 1

    # ------------------------------------------------------------------ history of returned estimates
    def append_history(self) -> None:
        self.root.append(np.full((self.H, 4, 4), np.nan))
        self.theta.append(np.full((self.H, N_THETA), np.nan))
        self.joints.append(np.full((self.H, self.J, 3), np.nan))
        self.present.append(np.zeros(self.H, bool))

    def set_history(self, h: int, frames, roots, thetas_full, joints) -> None:
        for n, t in enumerate(frames):
            row = t - self.first
            self.root[row][h] = roots[n]
            self.theta[row][h] = thetas_full[n]
            self.joints[row][h] = joints[n]
            self.present[row][h] = True

    def history(self) -> dict:
        """``w_T_root`` (T,H,4,4), ``theta`` (T,H,69), ``joints`` (T,H,J,3) (NaN where absent),
        ``present`` (T,H), for the frames with a history row."""
        if not self.root:
            return {"w_T_root": np.zeros((0, self.H, 4, 4)), "theta": np.zeros((0, self.H, N_THETA)),
                    "joints": np.zeros((0, self.H, self.J, 3)), "present": np.zeros((0, self.H), bool)}
        return {"w_T_root": np.stack(self.root), "theta": np.stack(self.theta),
                "joints": np.stack(self.joints), "present": np.stack(self.present)}

    def frame_estimate(self, t: int) -> FrameEstimate:
        n = t - self.first
        return FrameEstimate(t, self.root[n].copy(), self.theta[n].copy(), self.joints[n].copy(),
                             self.present[n].copy())

    # ------------------------------------------------------------------ cues over rows
    def gravity(self, cameras, stop: int | None = None) -> list:
        """Per camera the mean IMU gravity (3,) (unit) of the readings in rows < ``stop`` (default all),
        else that of the camera's own ``gravity``, or None."""
        rows = self.cues[:stop]
        out = []
        for i, cam in enumerate(cameras):
            g = [c.gravity[i] for c in rows if c.gravity is not None and np.isfinite(c.gravity[i]).all()]
            m = np.mean(g, axis=0) if g else mean_gravity(cam.gravity)
            out.append(None if m is None else m / np.linalg.norm(m))
        return out

    def body_views(self, h: int, stop: int | None = None, model: str | None = None):
        """Person h's regressor views in rows < ``stop`` (default all) whose β belong to ``model``:
        (betas (N,B), betas σ (N,), views per frame (F,)), or None without any."""
        bs, ss, views = [], [], []
        for c in self.cues[:stop]:
            if c.body is None or (model is not None and c.body_model != model):
                continue
            ok = np.isfinite(c.body["theta"][:, h, 0])
            if ok.any():
                bs.append(c.body["betas"][ok, h])
                ss.append(c.body["betas_sigma"][ok, h])
                views.append(int(ok.sum()))
        if not views:
            return None
        return np.concatenate(bs), np.concatenate(ss), np.asarray(views)

    def session(self, rows: slice, people, cameras, layout: str, ids, sources, model_name: str,
                gravity=None) -> Session:
        """Rows ``rows`` of the log as a Session of the people ``people`` (indices; ids ``ids``):
        keypoints, the regressor's views of ``model_name`` (other models' dropped), contact, the
        static cameras' depth views received up to the rows' end (each at its row, one received
        before the rows at their first frame: a static camera's depth holds for every frame; the
        latest per frame) and per camera the IMU gravity ``gravity`` (list of (3,) or None;
        default the readings up to the rows' end, :meth:`gravity`); moving cameras keep the
        records they are given (the window's, :func:`.moving.window_cameras`)."""
        n0, n1 = rows.start or 0, rows.stop if rows.stop is not None else len(self.uv)
        L = n1 - n0
        uv, conf = self.window(slice(n0, n1), people)
        cues = self.cues[n0:n1]
        body = None
        if any(c.body is not None and c.body_model == model_name for c in cues):
            C, P = uv.shape[0], len(people)
            B = next(c.body["betas"].shape[-1] for c in cues if c.body is not None and c.body_model == model_name)
            arr = {k: np.full((C, L, P) + (tail if tail is not None else (B,)), np.nan) for k, tail in BODY_TAILS.items()}
            for n, c in enumerate(cues):
                if c.body is not None and c.body_model == model_name:
                    for k in BODY_ARRAYS:
                        arr[k][:, n] = c.body[k][:, people]
            body = BodyInit(model_name, *(arr[k] for k in BODY_ARRAYS))
        contact = None
        if any(c.contact is not None for c in cues):
            contact = np.full((L, len(people), conf.shape[-1]), np.nan)
            for n, c in enumerate(cues):
                if c.contact is not None:
                    contact[n] = c.contact[people]
        depth = []
        for s, info in enumerate(sources):
            placed = {}
            for v in self.depth:
                n = v.t - self.first
                if v.source == s and n < n1:
                    placed[max(n - n0, 0)] = v
            if placed:
                frames = sorted(placed)
                depth.append(info.record(frames, np.stack([placed[f].values for f in frames]),
                                         np.stack([placed[f].conf for f in frames])))
        g = self.gravity(cameras, n1) if gravity is None else gravity
        cams = tuple(c if not c.static else   # moving: the window's own records (moving.window_cameras)
                     dataclasses.replace(c, gravity=g[i], gravity_sigma=c.gravity_sigma or np.radians(1.0))
                     if g[i] is not None else dataclasses.replace(c, gravity=None, gravity_sigma=None)
                     for i, c in enumerate(cameras))
        return Session(cams, tuple(ids), layout, uv, conf, depth=tuple(depth), body_init=body, contact=contact)

    # ------------------------------------------------------------------ checkpoint arrays
    def arrays(self, C: int, K: int, B: int) -> dict:
        """The measurement log as arrays: ``uv`` (N,C,H,K,2), ``conf`` (N,C,H,K); the cues: a flag per
        row and kind (``body_given`` …), the regressor's fields ``body_<field>`` (N,C,H,…),
        ``body_model`` (N,), ``contact`` (N,H,K), ``gravity`` (N,C,3), and per depth view m
        ``depth_rows`` / ``depth_sources`` (M,), ``depth_values_<m>``, ``depth_conf_<m>``; moving
        cameras also ``slam`` (N,C,4,4) the streamed trajectory poses (NaN: tracking lost)."""
        N, H = len(self.uv), self.H
        out = {"uv": np.stack(self.uv) if self.uv else np.zeros((0, C, H, K, 2)),
               "conf": np.stack(self.conf) if self.conf else np.zeros((0, C, H, K))}
        given = np.array([c.body is not None for c in self.cues], bool)
        out["body_given"] = given
        B = next((c.body["betas"].shape[-1] for c in self.cues if c.body is not None), B)
        for k, tail in BODY_TAILS.items():
            a = np.full((N, C, H) + (tail if tail is not None else (B,)), np.nan)
            for n, c in enumerate(self.cues):
                if c.body is not None:
                    a[n] = c.body[k]
            out[f"body_{k}"] = a
        out["body_model"] = np.array([c.body_model or "" for c in self.cues], dtype=str)
        out["contact_given"] = np.array([c.contact is not None for c in self.cues], bool)
        out["contact"] = np.stack([c.contact if c.contact is not None else np.full((H, K), np.nan)
                                   for c in self.cues]) if N else np.zeros((0, H, K))
        out["gravity_given"] = np.array([c.gravity is not None for c in self.cues], bool)
        out["gravity"] = np.stack([c.gravity if c.gravity is not None else np.full((C, 3), np.nan)
                                   for c in self.cues]) if N else np.zeros((0, C, 3))
        if self.C is not None:
            out["slam"] = np.stack(self.slam) if self.slam else np.zeros((0, C, 4, 4))
        out["depth_rows"] = np.array([v.t - self.first for v in self.depth], np.int64)
        out["depth_sources"] = np.array([v.source for v in self.depth], np.int64)
        for m, v in enumerate(self.depth):
            out[f"depth_values_{m}"] = v.values
            out[f"depth_conf_{m}"] = v.conf
        return out


def cues_from_arrays(a: dict, first: int) -> list[FrameCues]:
    """Per row the :class:`FrameCues` of a log written by :meth:`StreamLog.arrays` (``first``: the
    stream frame of row 0)."""
    N = len(a["uv"])
    out = []
    for n in range(N):
        c = FrameCues()
        if "body_given" in a and a["body_given"][n]:
            c.body = {k: np.array(a[f"body_{k}"][n]) for k in BODY_TAILS}
            c.body_model = str(a["body_model"][n])
        if "contact_given" in a and a["contact_given"][n]:
            c.contact = np.array(a["contact"][n])
        if "gravity_given" in a and a["gravity_given"][n]:
            c.gravity = np.array(a["gravity"][n])
        out.append(c)
    for m, (n, s) in enumerate(zip(a.get("depth_rows", ()), a.get("depth_sources", ()))):
        out[int(n)].depth.append(DepthView(int(s), first + int(n), np.array(a[f"depth_values_{m}"]),
                                           np.array(a[f"depth_conf_{m}"])))
    return out


__all__ = ["StreamLog", "cues_from_arrays", "good_people", "triangulable_people"]
