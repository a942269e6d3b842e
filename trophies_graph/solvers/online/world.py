"""The stream's global variables besides the camera poses: shapes β, the world's Sim(3), the floor.

With the cameras they form a component of iSAM2 of their own, never in a frame's clique (the
same policy as the cameras', :mod:`.cameras`): every frame's factors treat them as constants of
their current estimate and add their information, the frame's body marginalised, to the
accumulator of the camera step; every ``camera_every`` frames one HessianFactor over the cameras,
every person's β and the Sim(3) folds it in (:meth:`GlobalVariables.step`), and their new
estimate becomes the constants of the frames that follow. So β and — through the cameras and
the Sim(3) factors — the metric scale keep being refined as frames arrive. The warm-up's (and
an entry's) frames hand over their information with their bodies marginalised together, as
their batch solve had them (:func:`.frames.segment_information`).

The component holds, from the warm-up on (its solution as the starting point):

- per person ``b(h)``: β ~ N(0, σ_β²) (:func:`trophies_graph.graph.groups.shape_priors`) and the
  body regressor's β ~ N(β_reg, σ_reg²) over every view and frame so far
  (:func:`~trophies_graph.graph.groups.shape_prior_from`, as the batch over the whole take);
  the regressor prior changes as views arrive: iSAM2 holds every factor linearised once, so the
  change is added as the exact difference of the two quadratics, ½w₁‖β − m₁‖² − ½w₀‖β − m₀‖²;
- up to scale (cameras variable): the batch's world groups on the warm-up's window
  (:func:`trophies_graph.graph.world.add_sources_and_scene`: the camera source's Sim(3) with the
  camera-source pose factors and its gauge prior, IMU gravity attitude factors, the depth views'
  log-scales with their priors, scene points with their log-depth and projection factors), the
  world's origin and yaw held on the cameras (:meth:`GlobalVariables._gauge`), and the floor
  (:func:`~trophies_graph.graph.world.add_floor_plane`); a static camera's gravity is the mean
  of its readings, and a new mean enters as the difference of the linearised attitude factors
  (at the cameras' linearisation point).

The floor is not in the camera step: frames hold it as a constant (their feet on it) and its own
information (the body marginalised, the rest held) is folded — its height only, the normal
staying the warm-up's — whenever the soles in contact behind it have doubled. Measured on
static4 seed 0 (200 frames): with the floor's information in the camera step the world shrank
3.5 % as frames arrived (a free floor lets the frames' bias towards a smaller world act; held,
it anchors the warm-up's metric camera heights), with its normal updated too the world turned by
up to 4°; held, the scale error ended at 0.06 %.

Keys from :mod:`trophies_graph.keys`; world z up, metres, radians.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.plane import plane_from_nd, plane_to_nd
from trophies_graph import keys as K
from trophies_graph.geometry import Similarity
from trophies_graph.graph import groups
from trophies_graph.graph.contact import BodySize, source_units
from trophies_graph.graph.world import WorldKeys, add_floor_plane, add_sources_and_scene, gravity_factor, mean_gravity
from trophies_graph.init.scene import ScenePatches, scene_patches
from trophies_graph.init.world import World, initial_depth_scales
from trophies_graph.solvers.online.frames import hessian_factor, rows

_FRAME_LETTERS = (ord("x"), ord("q"))  # keys of frame variables (roots, θ); every other key is global
_MOVING_LETTERS = (ord("c"), ord("l"))  # and, with moving cameras, their poses and trajectory scales
#: σ (rad, m) of the world's yaw and origin (the cameras' mean yaw and centroid), held at the warm-up's
GAUGE_SIGMA = 1e-3


class GlobalVariables:
    """The global component of the stream (module docstring).

    ``config``: the OnlineConfig; ``model``: body model (B shape parameters); ``cameras``:
    CameraInfo tuple; ``H`` people; ``track``: the :class:`~.cameras.CameraTrack` whose step
    carries the accumulated information."""

    def __init__(self, config, model, cameras, H: int, track):
        self.pc, self.model = config.problem, model
        self.shapes = config.shapes == "variable"
        self.B, self.H, self.C = model.n_betas, H, len(cameras)
        self.cameras, self.track = tuple(cameras), track
        self.body_size = BodySize(model)
        self.plane: tuple | None = None          # current floor (n (3,), d)
        self.sim3: gtsam.Similarity3 | None = None  # current Sim(3) of the camera source (up to scale)
        self.s0 = 1.0                             # its scale at the warm-up (units of the metric residuals)
        self.prior = [None] * H                   # (m (B,), w) of the regressor β prior in iSAM2
        self.gravity_in = [None] * self.C         # gravity (3,) whose attitude factor is in iSAM2
        self.stats = [None] * H                   # running sums of the regressor's β views
        self._rows = 0                            # log rows already in the stats
        self.source = self.frame_id = None        # the camera source and its frame id (up to scale)
        self.sets: list[dict] = []                # per step the constants the frames use (β, floor, Sim(3))
        self.floor_info = None                    # the floor's own information since its last update
        self.floor_rows = 0                       # soles in contact behind it
        self.floor_folded = 0                     # soles in contact behind the floor's estimate
        self.keys: list[int] = []                 # the accumulated information's layout (cameras first)
        self.dims: list[int] = []
        self.world = False

    # ------------------------------------------------------------------ layout
    @property
    def variable(self) -> bool:
        """Whether there is anything to step (cameras, shapes or floor variable)."""
        return bool(self.keys)

    def person_parts(self) -> tuple:
        """Which parts a person-frame's global Jacobian has, in order: (cameras, β, floor, the
        world's Sim(3): the units of its metric residuals) flags."""
        return self.track.keys is not None, self.shapes, False, self.world

    def person_columns(self, h: int) -> np.ndarray:
        """Indices of person h's global columns [cameras | β_h | floor] in the layout."""
        cols, o = [], 0
        for k, d in zip(self.keys, self.dims):
            kind, owner, _ = K.describe(k)
            if kind in ("camera", "plane", "sim3") or (kind == "shape" and owner == h):
                cols.extend(range(o, o + d))
            o += d
        return np.asarray(cols, np.int64)

    def _set_layout(self) -> None:
        keys = list(self.track.keys or [])
        if self.shapes:
            keys += [K.shape(h) for h in range(self.H)]
        if self.world:
            keys.append(K.sim3(0))
        self.keys = keys
        self.dims = [{"camera": 6, "shape": self.B, "plane": 3, "sim3": 7}[K.describe(k)[0]] for k in keys]
        self._offset = np.concatenate([[0], np.cumsum(self.dims)]).astype(np.int64)
        self._cols = [self.person_columns(h) for h in range(self.H)]

    # ------------------------------------------------------------------ per frame
    @property
    def index(self) -> int:
        """Index of the current constants (what a frame linearised now records)."""
        return len(self.sets) - 1

    def snapshot(self, betas) -> None:
        """Record the current constants (β ``betas`` (H,B), floor, Sim(3)) as the next set."""
        self.sets.append({"betas": np.array(betas, dtype=np.float64), "plane": self.plane, "sim3": self.sim3})

    def constants(self, h: int, index: int | None = None) -> gtsam.Values:
        """Person h's global constants of a frame (β, floor, Sim(3); set ``index``, default the
        current) as Values."""
        c = self.sets[-1 if index is None else index]
        v = gtsam.Values()
        v.insert(K.shape(h), c["betas"][h])
        if c["plane"] is not None:
            v.insert(K.plane(0), plane_from_nd(*c["plane"]))
        if c["sim3"] is not None:
            v.insert(K.sim3(0), c["sim3"])
        return v

    def units(self, h: int):
        """``units`` of person h's metric "less motion" residuals (root smoothness, contact, floor
        heights): the world's scale up to scale (:func:`~trophies_graph.graph.contact.source_units`),
        body sizes with a rig (stationary contact only; None for the others)."""
        if self.sim3 is not None:
            return source_units(K.sim3(0), self.s0), source_units(K.sim3(0), self.s0)
        return None, self.body_size.units(K.shape(h))

    def accumulate(self, h: int, infos) -> None:
        """Add person h's frame information: (S, s, f) over its global columns to the camera step,
        the floor's own (S, s, f, soles in contact) to the floor's accumulator."""
        info, floor = infos if isinstance(infos, tuple) and len(infos) == 2 else (infos, None)
        if floor is not None:
            if self.floor_info is None:
                self.floor_info = [floor[0].copy(), floor[1].copy(), floor[2]]
            else:
                self.floor_info[0] += floor[0]
                self.floor_info[1] += floor[1]
                self.floor_info[2] += floor[2]
            self.floor_rows += floor[3]
        if info is None or not self.keys:
            return
        S, s, f = info
        n = self._offset[-1]
        cols = self._cols[h]
        SS, ss = np.zeros((n, n)), np.zeros(n)
        SS[np.ix_(cols, cols)] = S
        ss[cols] = s
        self.track.add((SS, ss, f))

    # ------------------------------------------------------------------ start
    def start(self, graph, values, warm, window, log, betas) -> None:
        """The component at the warm-up's solution: β variables at ``betas`` (H,B) with their
        priors, and up to scale the world groups of the ``window`` session (its solution in
        ``warm.world``), with the regressor priors of the views in ``log`` so far."""
        if self.shapes:
            for h in range(self.H):
                k = K.shape(h)
                values.insert(k, np.asarray(betas[h], dtype=np.float64))
                for f in groups.shape_priors(k, self.model, self.pc):
                    graph.add(f)
        if warm.world is not None:
            self._start_world(graph, values, warm.world, window)
        self._set_layout()
        self.snapshot(betas)
        if self.shapes:
            point = gtsam.Values()
            for h in range(self.H):
                point.insert(K.shape(h), np.asarray(betas[h], dtype=np.float64))
            for f in self._prior_deltas(log, point):
                graph.add(f)

    def _start_world(self, graph, values, w: dict, window) -> None:
        s = float(w["sim3"][0])
        R, t = np.asarray(w["sim3"][1:10]).reshape(3, 3), np.asarray(w["sim3"][10:13])
        self.sim3, self.s0 = gtsam.Similarity3(gtsam.Rot3(R), t, s), s
        self.source, self.frame_id = str(w["source"]), str(w["frame"])
        if self.track.keys is not None:
            lens = np.asarray(w["depth_init_len"], np.int64)
            parts = np.split(np.asarray(w["depth_init"], dtype=np.float64), np.cumsum(lens)[:-1]) if len(lens) else []
            scene = None
            if "scene_points" in w:
                scene = ScenePatches(np.asarray(w["scene_points"], dtype=np.float64), np.asarray(w["scene_view"]),
                                     np.asarray(w["scene_point"]), np.asarray(w["scene_centroid"]),
                                     np.asarray(w["scene_pixel"]),
                                     [tuple(int(x) for x in v) for v in np.asarray(w["scene_views"])])
            fid = str(w["frame"])
            world = World(None, {fid: Similarity(s, R, s * t)}, str(w["source"]), fid, {}, [],
                          dict(enumerate(parts)), scene, None)
            out = WorldKeys()
            add_sources_and_scene(graph, values, window, world, self.pc, np.arange(window.n_frames),
                                  lambda i, t: K.camera(i), out)
            graph.add(self._gauge())
            for k, a in zip(np.asarray(w["depth_keys"]), np.asarray(w["depth_values"])):
                if values.exists(int(k)):
                    values.update(int(k), np.array([float(a)]))
            for k in out.point_keys:
                values.update(k, np.asarray(w["scene_solved"][K.describe(k)[2]], dtype=np.float64))
            if self.pc.gravity:
                self.gravity_in = [mean_gravity(c.gravity) for c in window.cameras]
            self.world = True
        if "plane" in w and self.pc.plane:
            n0, d0 = np.asarray(w["plane_init"][:3]), float(w["plane_init"][3])
            add_floor_plane(graph, values, (n0, d0), self.pc)
            n, d = np.asarray(w["plane"][:3], dtype=np.float64), float(w["plane"][3])
            values.update(K.plane(0), plane_from_nd(n, d))
            self.plane = (n, d)

    def _gauge(self) -> gtsam.LinearContainerFactor:
        """The world's origin and yaw held at the warm-up's (σ :data:`GAUGE_SIGMA`): the directions
        nothing measures with static cameras up to scale (a rigid motion of the whole world about
        the vertical, a shift). Held on the cameras — their centroid and mean yaw — rather than on
        the Sim(3), to which each camera is tied only within its source's σ. With right
        perturbations ξ_i = [ω_i, v_i] of w_T_c_i = (R_i, c_i): δc̄ = (1/C) Σ R_i v_i and
        δyaw = (1/C) Σ e_zᵀ R_i ω_i, linear rows at the warm-up's cameras; tilt and scale (about
        the centroid) stay free (gravity, the floor, depth and the bodies measure them)."""
        cams = self.track.sets[0]
        C = len(cams)
        U = np.zeros((4, 6 * C))
        for i, T in enumerate(cams):
            R = T[:3, :3]
            U[:3, 6 * i + 3:6 * i + 6] = R / C
            U[3, 6 * i:6 * i + 3] = R[2] / C
        G = U.T @ U / GAUGE_SIGMA ** 2
        point = gtsam.Values()
        for i, k in enumerate(self.track.keys):
            point.insert(k, gtsam.Pose3(cams[i]))
        return gtsam.LinearContainerFactor(hessian_factor(self.track.keys, [6] * C, G, np.zeros(6 * C), 0.0), point)

    # ------------------------------------------------------------------ the regressor's β prior
    def _update_stats(self, log) -> None:
        """Fold the log rows not seen yet into the running sums of each person's β views."""
        name = self.model.name
        for c in log.cues[self._rows:]:
            if c.body is None or c.body_model != name or c.body["betas"].shape[-1] != self.B:
                continue
            ok = np.isfinite(c.body["theta"][..., 0])  # (C, H)
            for h in np.flatnonzero(ok.any(0)):
                st = self.stats[h]
                if st is None:
                    st = self.stats[h] = [np.zeros(self.B), 0, [], []]
                v = ok[:, h]
                st[0] += c.body["betas"][v, h].sum(0)
                st[1] += int(v.sum())
                st[2].extend(c.body["betas_sigma"][v, h].tolist())
                st[3].append(int(v.sum()))
        self._rows = len(log.cues)

    def regressor_prior(self, h: int):
        """(mean β (B,), σ) of person h's regressor views so far, or None
        (:func:`~trophies_graph.graph.groups.shape_prior_from`)."""
        st = self.stats[h]
        if st is None or not self.pc.body_prior:
            return None
        views = max(1.0, float(np.mean(st[3])))
        return st[0] / st[1], float(np.median(st[2])) / np.sqrt(views)

    def _prior_deltas(self, log, point) -> list:
        """LinearContainerFactors taking each person's regressor β prior in iSAM2 from (m₀, w₀) to
        the views so far (m₁, w₁): ½(f − 2δᵀg + δᵀGδ) with G = (w₁ − w₀)I, g = −[w₁(β̄ − m₁) −
        w₀(β̄ − m₀)], f = w₁‖β̄ − m₁‖² − w₀‖β̄ − m₀‖², β̄ = ``point``'s β (exact: the prior is quadratic)."""
        self._update_stats(log)
        out = []
        for h in range(self.H):
            reg = self.regressor_prior(h)
            if reg is None:
                continue
            m1, w1 = np.asarray(reg[0]), 1.0 / reg[1] ** 2
            m0, w0 = self.prior[h] if self.prior[h] is not None else (np.zeros(self.B), 0.0)
            if w1 == w0 and np.array_equal(m1, m0):
                continue
            k = K.shape(h)
            b = np.asarray(point.atVector(k))
            e1, e0 = b - m1, b - m0
            G = (w1 - w0) * np.eye(self.B)
            g = -(w1 * e1 - w0 * e0)
            f = float(w1 * e1 @ e1 - w0 * e0 @ e0)
            one = gtsam.Values()
            one.insert(k, b)
            out.append(gtsam.LinearContainerFactor(gtsam.HessianFactor(k, G, g, f), one))
            self.prior[h] = (m1, w1)
        return out

    # ------------------------------------------------------------------ gravity
    def _gravity_deltas(self, log) -> list:
        """Per static camera whose mean IMU gravity changed: linearised new − old attitude factor at
        the camera's linearisation point (the warm-up's cameras: nothing is relinearised)."""
        if not (self.world and self.pc.gravity):
            return []
        out = []
        for i, g in enumerate(log.gravity(self.cameras)):
            old = self.gravity_in[i]
            if g is None or (old is not None and np.allclose(g, old, rtol=0, atol=1e-12)):
                continue
            k = K.camera(i)
            point = gtsam.Values()
            point.insert(k, gtsam.Pose3(self.track.sets[0][i]))
            sig = self.cameras[i].gravity_sigma
            A1, r1 = rows(gravity_factor(k, g, sig), point)
            G, gv, f = A1.T @ A1, -(A1.T @ r1), float(r1 @ r1)
            if old is not None:
                A0, r0 = rows(gravity_factor(k, old, sig), point)
                G, gv, f = G - A0.T @ A0, gv + A0.T @ r0, f - float(r0 @ r0)
            out.append(gtsam.LinearContainerFactor(gtsam.HessianFactor(k, G, gv, f), point))
            self.gravity_in[i] = np.array(g)
        return out

    # ------------------------------------------------------------------ the step
    def step(self, smoother, t: int, log, roster, force: bool = False) -> bool:
        """The camera step with every global variable (one HessianFactor over the layout at the
        constants the frames used, the prior and gravity changes in the same update); then the new
        estimates become the constants: cameras (the track's next set), β of the people with a
        shape (their kernels re-prepared), floor, Sim(3). Returns whether a step was taken."""
        extra_keys = self.keys[len(self.track.keys or []):]
        point = gtsam.Values()
        for k in extra_keys:
            kind, owner, _ = K.describe(k)
            point.insert(k, np.asarray(roster.betas[owner], dtype=np.float64) if kind == "shape"
                         else plane_from_nd(*self.plane) if kind == "plane" else self.sim3)
        factors = gtsam.NonlinearFactorGraph()
        for f in (self._prior_deltas(log, point) if self.shapes else []) + self._gravity_deltas(log):
            factors.add(f)
        if self.floor_info is not None and self.floor_rows >= max(self.floor_folded, 1):
            plane = gtsam.Values()
            plane.insert(K.plane(0), plane_from_nd(*self.plane))
            S, s, f = self.floor_info
            # the height only (δd, the plane's third local coordinate; its normal held): the feet's
            # tilt would turn the floor and, through the frames it anchors, the world with it
            G, g = np.zeros((3, 3)), np.zeros(3)
            G[2, 2], g[2] = S[2, 2], s[2]
            factors.add(gtsam.LinearContainerFactor(gtsam.HessianFactor(K.plane(0), G, g, f), plane))
            self.floor_folded += self.floor_rows
            self.floor_info, self.floor_rows = None, 0
        if factors.size():
            force = True
        if not self.track.step(smoother, t, force, (extra_keys, self.dims[len(self.track.keys or []):], point,
                                                     factors)):
            return False
        isam = smoother.isam
        if self.shapes:
            for h in np.flatnonzero(roster.shape_known):
                roster.set_shape(h, np.asarray(isam.calculateEstimateVector(K.shape(h))))
        if self.plane is not None:
            gk = K.plane(0)
            lp = isam.getLinearizationPoint().atOrientedPlane3(gk)
            self.plane = plane_to_nd(lp.retract(isam.getDelta().at(gk)))
        if self.sim3 is not None and self.world:
            self.sim3 = isam.calculateEstimateSimilarity3(K.sim3(0))
        self.snapshot(roster.betas)
        return True

    # ------------------------------------------------------------------ restarts
    @staticmethod
    def carry(isam, moving: bool = False) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """The global component of ``isam`` to carry into a new ISAM2: every factor on global keys
        only and those keys' linearisation points (the component is disconnected from the
        frames', so this is its exact marginal; with the same points, the same linear system).
        ``moving``: the camera poses and trajectory scales are frame variables (:mod:`.moving`)."""
        frame = _FRAME_LETTERS + (_MOVING_LETTERS if moving else ())
        lp = isam.getLinearizationPoint()
        factors = isam.getFactorsUnsafe()
        graph, keys = gtsam.NonlinearFactorGraph(), set()
        for i in range(factors.size()):
            f = factors.at(i)
            if f is None:
                continue
            ks = list(f.keys())
            if ks and all(gtsam.Symbol(k).chr() not in frame for k in ks):
                graph.add(f)
                keys.update(ks)
        values = gtsam.Values()
        for k in sorted(keys):
            kind = K.describe(k)[0]
            if kind == "camera":
                values.insert(k, lp.atPose3(k))
            elif kind in ("shape", "depth_scale"):
                values.insert(k, np.asarray(lp.atVector(k)))
            elif kind == "plane":
                values.insert(k, lp.atOrientedPlane3(k))
            elif kind == "sim3":
                values.insert(k, lp.atSimilarity3(k))
            elif kind == "point":
                values.insert(k, np.asarray(lp.atPoint3(k)))
        return graph, values

    def batch_world(self, session, cams, people, T: int) -> World:
        """The alignment stage's :class:`~trophies_graph.init.world.World` of the online estimate,
        for a batch solve of ``session`` (the log) from it: the current Sim(3) and floor, the
        cameras ``cams`` (C,4,4), the ``people`` (PersonInit), the depth views' initial scales and
        scene patches sampled from ``session``'s depth at those cameras, as the alignment stage does."""
        s = self.sim3.scale()
        A = Similarity(s, self.sim3.rotation().matrix(), s * np.asarray(self.sim3.translation()))
        w_T_c = np.repeat(np.asarray(cams)[None], T, axis=0)
        depth_scale = initial_depth_scales(session, A)
        scene = scene_patches(session, w_T_c, depth_scale) if session.depth else None
        fid = self.frame_id
        return World(w_T_c, {fid: A}, self.source, fid, {}, list(people), depth_scale, scene, self.plane)

    def estimate_info(self) -> dict:
        """The current global estimates for an Estimate's info (floor (4,), source scale)."""
        out = {}
        if self.sim3 is not None:
            out["source_scales"] = {"camera source": float(self.sim3.scale())}
        return out


__all__ = ["GlobalVariables"]
