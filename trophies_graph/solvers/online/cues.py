"""The per-frame front-end measurements of the stream besides the keypoints, checked on arrival.

``OnlineEstimator.add_frame`` takes, as the session holds them (:func:`frame_cues` gives them for
frame t of a session):

- ``body``: the body regressor's output of the frame (HMR2 / TRAM / GVHMR per view): a mapping
  person id → per-view arrays named as :data:`~trophies_graph.session.records.BODY_ARRAYS`
  (``c_T_root`` (C,4,4), ``theta`` (C,69) rad, ``betas`` (C,B), ``rot_sigma`` (C,),
  ``trans_sigma`` (C,3), ``theta_sigma`` (C,), ``betas_sigma`` (C,); a view without an estimate
  is NaN, as in :class:`~trophies_graph.session.records.BodyInit`) and optionally ``model`` (the
  body model β belongs to; default the estimator's), or a ``BodyInit`` of this one frame
  (C×1×H over the estimator's people);
- ``contact`` (H,K): contact probabilities of the layout's keypoints in [0, 1], NaN = unknown;
- ``gravity`` (C,3): IMU gravity per camera in the camera frame (unit, pointing down), a row of
  NaN for a camera without a reading;
- ``depth``: :class:`~trophies_graph.session.records.DepthSource` records holding a view of this
  frame (their other frames are ignored).

Bad input never raises out of ``add_frame``: the offending part is skipped for that frame and
counted (:attr:`CueChecker.skipped`, reported in the estimate's ``info["skipped"]``) with one
logged warning per reason — a person not in the session, missing regressor fields or shapes, NaN
or non-positive σ in a view that has an estimate, contact probabilities outside [0, 1] or of the
wrong shape, a gravity row that is not a unit vector, a depth map of another size than its
source's first, a depth source on an unknown or moving camera.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from trophies_graph.body.model import N_THETA
from trophies_graph.errors import InputError
from trophies_graph.session.records import BODY_ARRAYS, BodyInit, DepthSource

log = logging.getLogger(__name__)

#: trailing shape of each regressor field (B: the shape parameters)
BODY_TAILS = {"c_T_root": (4, 4), "theta": (N_THETA,), "betas": None, "rot_sigma": (), "trans_sigma": (3,),
              "theta_sigma": (), "betas_sigma": ()}
_SIGMAS = ("rot_sigma", "trans_sigma", "theta_sigma", "betas_sigma")
#: |‖g‖ − 1| allowed for an IMU gravity reading
GRAVITY_TOL = 1e-3
# what malformed input raises while it is read (never out of add_frame)
_BAD = (TypeError, ValueError, KeyError, AttributeError, IndexError)


@dataclass
class DepthView:
    """One depth view of the stream: source index ``source`` (into the estimator's
    :attr:`CueChecker.sources`), the stream frame ``t`` it belongs to, ``values`` (h,w) or
    (h,w,3), ``conf`` (h,w)."""

    source: int
    t: int
    values: np.ndarray
    conf: np.ndarray


@dataclass
class FrameCues:
    """One frame's checked cues: ``body`` field → (C,H,…) arrays (NaN where no view) or None,
    ``body_model`` the model its β belongs to, ``contact`` (H,K) (NaN = unknown) or None,
    ``gravity`` (C,3) (NaN rows) or None, ``depth`` the new depth views."""

    body: dict | None = None
    body_model: str | None = None
    contact: np.ndarray | None = None
    gravity: np.ndarray | None = None
    depth: list = field(default_factory=list)

    def body_present(self) -> np.ndarray | None:
        """(C,H) bool: views with a regressor estimate (None without body)."""
        return None if self.body is None else np.isfinite(self.body["theta"][..., 0])


def body_of_frame(body_init: BodyInit, people, t: int) -> dict:
    """Frame ``t`` of ``body_init`` (C,T,H) as ``add_frame``'s ``body``: person id → per-view arrays."""
    out = {}
    for h, pid in enumerate(people):
        d = {name: getattr(body_init, name)[:, t, h] for name in BODY_ARRAYS}
        if np.isfinite(d["theta"][:, 0]).any():
            d["model"] = body_init.model
            out[pid] = d
    return out


def frame_cues(session, t: int, depth: bool = False) -> dict:
    """The cues of frame ``t`` of ``session`` as ``add_frame`` keyword arguments: the regressor's
    views, the contact probabilities, per-frame IMU gravity (a camera's constant gravity is in its
    ``CameraInfo`` already) and, with ``depth``, the depth sources with a view of frame t (an
    estimator made by ``from_session`` already has them)."""
    kw = {}
    if session.body_init is not None:
        kw["body"] = body_of_frame(session.body_init, session.people, t)
    if session.contact is not None:
        kw["contact"] = session.contact[t]
    if any(c.gravity is not None and c.gravity.ndim == 2 for c in session.cameras):
        g = np.full((session.n_cameras, 3), np.nan)
        for i, c in enumerate(session.cameras):
            if c.gravity is not None and c.gravity.ndim == 2:
                g[i] = c.gravity[t]
        kw["gravity"] = g
    if depth:
        kw["depth"] = [d for d in session.depth if t in d.frames]
    return kw


@dataclass
class DepthSourceInfo:
    """What the stream keeps of a depth source: its identity and everything but the views."""

    source: str
    camera: str
    camera_index: int
    kind: str
    grid: tuple
    to_image: np.ndarray
    scale_known: bool
    rel_error: float

    def to_json(self) -> dict:
        return {"source": self.source, "camera": self.camera, "camera_index": self.camera_index, "kind": self.kind,
                "grid": list(self.grid), "to_image": np.asarray(self.to_image).tolist(),
                "scale_known": bool(self.scale_known), "rel_error": float(self.rel_error)}

    @classmethod
    def from_json(cls, d: dict) -> "DepthSourceInfo":
        return cls(d["source"], d["camera"], int(d["camera_index"]), d["kind"], tuple(d["grid"]),
                   np.asarray(d["to_image"], dtype=np.float64), bool(d["scale_known"]), float(d["rel_error"]))

    def record(self, frames, values, conf) -> DepthSource:
        """A DepthSource of this source with the views ``values`` (N,h,w[,3]) at ``frames`` (N,)."""
        return DepthSource(self.source, self.camera, self.kind, np.asarray(frames, np.int64), values, conf,
                           self.to_image, self.scale_known, self.rel_error)


class CueChecker:
    """Checks each frame's cues against the estimator's cameras, people, layout and body model;
    keeps the depth sources seen so far and the count of skipped inputs per reason."""

    def __init__(self, cameras, people, n_keypoints: int, model):
        self.cameras, self.people = tuple(cameras), tuple(people)
        self.C, self.H, self.K = len(self.cameras), len(self.people), n_keypoints
        self.model = model
        self.index = {p: h for h, p in enumerate(self.people)}
        self.cam_index = {c.name: i for i, c in enumerate(self.cameras)}
        self.sources: list[DepthSourceInfo] = []
        self.skipped: dict[str, int] = {}

    # ------------------------------------------------------------------ warnings
    def skip(self, reason: str, t: int, detail: str) -> None:
        """Count a skipped input; the first of each reason is logged as a warning."""
        n = self.skipped.get(reason, 0)
        self.skipped[reason] = n + 1
        (log.warning if n == 0 else log.debug)("online: frame %d: %s skipped (%s)%s", t, reason, detail,
                                               "; later ones are counted in the estimate's info" if n == 0 else "")

    # ------------------------------------------------------------------ one frame
    def check(self, t: int, body=None, contact=None, gravity=None, depth=None) -> FrameCues:
        cues = FrameCues()
        try:
            if body is not None:
                cues.body, cues.body_model = self._body(t, body)
        except _BAD as exc:
            cues.body = None
            self.skip("body_missing", t, f"{type(exc).__name__}: {exc}")
        for name, value, fn in (("contact", contact, self._contact), ("gravity", gravity, self._gravity)):
            try:
                if value is not None:
                    setattr(cues, name, fn(t, value))
            except _BAD as exc:
                self.skip(f"{name}_shape", t, f"{type(exc).__name__}: {exc}")
        try:
            records = list(depth or ())
        except TypeError:
            self.skip("depth_bad", t, f"expected DepthSource records, got {type(depth).__name__}")
            records = []
        for rec in records:
            v = self.depth_view(t, rec)
            if v is not None and all(u.source != v.source for u in cues.depth):
                cues.depth.append(v)
        return cues

    def _body(self, t, body):
        if isinstance(body, BodyInit):
            if body.c_T_root.shape[1:3] != (1, self.H) or body.c_T_root.shape[0] != self.C:
                self.skip("body_missing", t, f"a BodyInit of one frame is C×1×H = {self.C}×1×{self.H}, got "
                          f"{body.c_T_root.shape[:3]}")
                return None, None
            body = body_of_frame(body, self.people, 0)
        if not hasattr(body, "items"):
            self.skip("body_missing", t, f"expected a mapping person id → regressor arrays, got {type(body).__name__}")
            return None, None
        B = self.model.n_betas
        out, model_name = None, None
        for pid, d in body.items():
            h = self.index.get(pid)
            if h is None:
                self.skip("body_unknown_person", t, f"person {pid!r} is not one of {list(self.people)}")
                continue
            arrays = self._person_body(t, pid, d)
            if arrays is None:
                continue
            name = str(d.get("model", self.model.name)) if hasattr(d, "get") else self.model.name
            if model_name is not None and name != model_name:
                self.skip("body_other_model", t, f"person {pid!r}: model {name!r}, another person {model_name!r}")
                continue
            model_name = name
            if out is None:
                out = {k: np.full((self.C, self.H) + (v.shape[2:]), np.nan) for k, v in arrays.items()}
            for k, v in arrays.items():
                if k == "betas" and v.shape[-1] != out[k].shape[-1]:
                    self.skip("body_missing", t, f"person {pid!r}: {v.shape[-1]} betas, another person "
                              f"{out[k].shape[-1]}")
                    break
                out[k][:, h] = v[:, 0]
        if out is not None and model_name == self.model.name and out["betas"].shape[-1] != B:
            self.skip("body_missing", t, f"{out['betas'].shape[-1]} betas for model {model_name!r} of {B}")
            return None, None
        return out, model_name

    def _person_body(self, t, pid, d):
        """Person ``pid``'s views as (C,1,…) arrays, views with a bad value removed; None if unusable."""
        try:
            arrays = {}
            for name, tail in BODY_TAILS.items():
                a = np.array(d[name], dtype=np.float64)
                if tail is None:
                    if a.ndim != 2 or a.shape[0] != self.C or a.shape[1] == 0:
                        raise ValueError(f"{name}: expected shape (C,B) = ({self.C},B), got {a.shape}")
                elif a.shape != (self.C,) + tail:
                    raise ValueError(f"{name}: expected shape {(self.C,) + tail}, got {a.shape}")
                arrays[name] = a[:, None]
        except (KeyError, TypeError, ValueError) as exc:
            self.skip("body_missing", t, f"person {pid!r}: {type(exc).__name__}: {exc}")
            return None
        flat = {k: v.reshape(self.C, -1) for k, v in arrays.items()}
        present = np.isfinite(flat["theta"]).any(1)
        bad = np.zeros(self.C, bool)
        for k, v in flat.items():
            bad |= present & ~np.isfinite(v).all(1)
            if k in _SIGMAS:
                with np.errstate(invalid="ignore"):
                    bad |= present & ~(v > 0).all(1)
        T4 = arrays["c_T_root"][:, 0]
        with np.errstate(invalid="ignore"):
            R = T4[:, :3, :3]
            rigid = (np.abs(np.einsum("cji,cjk->cik", R, R) - np.eye(3)).max(axis=(1, 2)) < 1e-6) & \
                (np.abs(T4[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(1) < 1e-9)
        bad |= present & ~rigid
        if bad.any():
            self.skip("body_nan", t, f"person {pid!r}: views {np.flatnonzero(bad).tolist()} with NaN, inf, a "
                      "non-positive σ or a non-rigid pose")
            present &= ~bad
        if not present.any():
            return None
        for k in arrays:
            arrays[k][~present] = np.nan
        return arrays

    def _contact(self, t, contact):
        p = np.array(contact, dtype=np.float64) if contact is not None else None
        if p is None or p.shape != (self.H, self.K):
            self.skip("contact_shape", t, f"expected shape (H,K) = ({self.H},{self.K}), got "
                      f"{None if p is None else p.shape}")
            return None
        with np.errstate(invalid="ignore"):
            bad = ((p < 0) | (p > 1) | np.isinf(p)).any(1)
        if bad.any():
            self.skip("contact_range", t, f"people {np.flatnonzero(bad).tolist()}: probabilities outside [0, 1]")
            p[bad] = np.nan
        return p

    def _gravity(self, t, gravity):
        g = np.array(gravity, dtype=np.float64)
        if g.shape != (self.C, 3):
            self.skip("gravity_shape", t, f"expected shape (C,3) = ({self.C},3), got {g.shape}")
            return None
        ok = np.isfinite(g).all(1)
        with np.errstate(invalid="ignore"):
            off = ok & (np.abs(np.linalg.norm(g, axis=1) - 1.0) > GRAVITY_TOL)
        partial = ~ok & np.isfinite(g).any(1)
        if (off | partial).any():
            self.skip("gravity_bad", t, f"cameras {np.flatnonzero(off | partial).tolist()}: not a unit vector")
        moving = np.array([not c.static for c in self.cameras]) & ok
        g[off | partial | moving] = np.nan
        return g

    def depth_view(self, t, rec) -> DepthView | None:
        """The view of frame ``t`` of the depth record ``rec`` (its source registered on first sight)."""
        if not isinstance(rec, DepthSource):
            self.skip("depth_bad", t, f"expected a DepthSource, got {type(rec).__name__}")
            return None
        m = np.flatnonzero(np.asarray(rec.frames) == t)
        if not len(m):
            return None
        s = self.source_index(t, rec)
        if s is None:
            return None
        info = self.sources[s]
        values, conf = rec.values[m[0]], rec.conf[m[0]]
        if values.shape[:2] != info.grid or rec.kind != info.kind:
            self.skip("depth_size", t, f"source {rec.source!r} camera {rec.camera!r}: a {rec.kind} map of "
                      f"{values.shape[:2]}, the source's first was a {info.kind} of {info.grid}")
            return None
        return DepthView(s, t, np.array(values), np.array(conf))

    def check_logged(self, cues: FrameCues, where: str) -> FrameCues:
        """``cues`` as a checkpoint's log holds them (checked once already): every array of the
        shape :meth:`check` gives, else :class:`InputError` naming ``where`` (a corrupt file)."""
        def expect(name, a, shape):
            a = np.asarray(a)
            if a.dtype.kind != "f" or a.shape != shape:
                raise InputError(f"{where}: {name}: expected float {shape}, got {a.dtype.name} {a.shape}")

        if cues.body is not None:
            if set(cues.body) != set(BODY_TAILS):
                raise InputError(f"{where}: body: fields {sorted(cues.body)}, expected {sorted(BODY_TAILS)}")
            for k, tail in BODY_TAILS.items():
                a = np.asarray(cues.body[k])
                expect(f"body {k}", a, (self.C, self.H) + (tail if tail is not None else a.shape[2:3]))
                if tail is None and a.ndim != 3:
                    raise InputError(f"{where}: body {k}: expected (C,H,B), got {a.shape}")
        if cues.contact is not None:
            expect("contact", cues.contact, (self.H, self.K))
        if cues.gravity is not None:
            expect("gravity", cues.gravity, (self.C, 3))
        for v in cues.depth:
            if not 0 <= v.source < len(self.sources):
                raise InputError(f"{where}: depth view of source {v.source}, {len(self.sources)} sources known")
            grid = self.sources[v.source].grid
            if np.asarray(v.values).shape[:2] != grid or np.asarray(v.conf).shape != grid:
                raise InputError(f"{where}: depth view of source {v.source}: expected a {grid} grid, got "
                                 f"{np.asarray(v.values).shape} / {np.asarray(v.conf).shape}")
        return cues

    def source_index(self, t, rec) -> int | None:
        for s, info in enumerate(self.sources):
            if info.source == rec.source and info.camera == rec.camera:
                return s
        i = self.cam_index.get(rec.camera)
        if i is None or not self.cameras[i].static:
            self.skip("depth_camera", t, f"source {rec.source!r}: camera {rec.camera!r} "
                      f"{'is not one of ' + str(list(self.cam_index)) if i is None else 'moves'}; "
                      "the stream uses static cameras' depth")
            return None
        self.sources.append(DepthSourceInfo(rec.source, rec.camera, i, rec.kind, tuple(rec.values.shape[1:3]),
                                            np.asarray(rec.to_image), bool(rec.scale_known), float(rec.rel_error)))
        return len(self.sources) - 1


__all__ = ["BODY_TAILS", "CueChecker", "DepthSourceInfo", "DepthView", "FrameCues", "body_of_frame", "frame_cues"]
