"""A 4D viewer in the browser (viser, optional extra ``viewer``): ``trophies-graph view ESTIMATE``.

The scene, in our world (z up, metres; viser's up direction set to +z):

- ``/floor``: a grid on the estimate's floor plane (z = 0 when it has none);
- ``/cameras/<name>``: each camera as a frustum (field of view and aspect from the session's
  intrinsics, else 60° and 16:9), OpenCV axes, moved every frame for a moving camera;
- ``/people/<id>/bones`` and ``/joints``: each person's skeleton at the current frame in the
  person's colour (:mod:`trophies_graph.io.colors`), hidden where the person is absent;
- ``/scene_points``: the estimate's scene points;
- ``/sigma/...``: 1σ ellipsoids of the joints (``person<h>/points`` covariances) and of the
  static camera centres (``camera_center``), shown with the *uncertainty* checkbox and drawn
  *σ drawn ×* times larger than 1σ (millimetre ellipsoids are invisible at room scale).

Controls (right panel): a frame slider, *play* (at the estimate's frame rate × *speed*), the
uncertainty toggle, and the people with their colours. The server binds to 127.0.0.1 unless
another host is given.
"""

from __future__ import annotations

import contextlib
import io
import threading
import time

import numpy as np

from trophies_graph.errors import InputError, import_optional
from trophies_graph.io.colors import CAMERA_COLOR, SCENE_POINT_COLOR, color_name
from trophies_graph.io.gltf import floor_frame
from trophies_graph.io.motion import check_session_matches, prepare_people
from trophies_graph.io.rrd import ellipsoid_axes

__all__ = ["Viewer", "serve"]

_ELLIPSOID_SUBDIV = 1


def _wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


class Viewer:
    """A running viser server showing one estimate (see the module docstring).

    ``url`` is where to open it; :meth:`show_frame` moves the timeline; :meth:`stop` ends it.
    """

    def __init__(self, estimate, session=None, model=None, *, host: str = "127.0.0.1", port: int = 8080,
                 uncertainty: bool = False, sigma_scale: float = 1.0, verbose: bool = False):
        viser = import_optional("viser", "viewer", "the browser viewer (trophies-graph view)")
        if session is not None:
            check_session_matches(estimate, session)
        self.estimate, self.session = estimate, session
        self.people = prepare_people(estimate, session, model)
        dt = np.diff(np.asarray(estimate.times, dtype=np.float64))
        self.rate = 1.0 / float(np.median(dt)) if len(dt) else 30.0  # playback only
        self.T = estimate.n_frames
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._verbose = verbose
        try:
            with self._quiet():  # viser prints a banner of its own
                self.server = viser.ViserServer(host=host, port=int(port), verbose=verbose)
        except OSError as exc:
            raise InputError(f"viewer: cannot listen on {host}:{port} ({exc.strerror or exc})") from None
        self.host, self.port = host, int(self.server.get_port())
        try:
            self._build_static()
            self._build_gui(uncertainty, sigma_scale)
            self.show_frame(0)
        except BaseException:
            with self._quiet():
                self.server.stop()
            raise
        self._player = threading.Thread(target=self._play_loop, name="trophies-graph-viewer-play", daemon=True)
        self._player.start()

    def _quiet(self):
        return contextlib.nullcontext() if self._verbose else contextlib.redirect_stdout(io.StringIO())

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    # ------------------------------------------------------------------ scene
    def _build_static(self) -> None:
        sc, est = self.server.scene, self.estimate
        sc.set_up_direction("+z")
        cams = est.w_T_c[:, :, :3, 3].reshape(-1, 3)
        pts = [m.joints[m.present].reshape(-1, 3) for m in self.people if m.present.any()]
        body = np.concatenate(pts) if pts else cams
        centre = body.mean(axis=0)
        extent = float(max(2.0, np.max(np.linalg.norm(np.concatenate([cams, body]) - centre, axis=1))))
        floor = est.floor if est.floor is not None else np.array([0.0, 0.0, 1.0, 0.0])
        on_plane, R = floor_frame(floor, centre)
        n = R[:, 2]
        size = 2 * np.ceil(1.3 * extent)
        sc.add_grid("/floor", width=size, height=size, plane="xy", cell_size=0.5, section_size=1.0,
                    position=on_plane, wxyz=_wxyz(R))
        self._intrinsics = [c.intrinsics for c in self.session.cameras] if self.session is not None else None
        for i in range(len(est.camera_names)):
            self._draw_camera(i, 0)
        sp = est.info.get("scene_points")
        if sp is not None and len(np.asarray(sp)):
            sc.add_point_cloud("/scene_points", points=np.asarray(sp, dtype=np.float32).reshape(-1, 3),
                               colors=SCENE_POINT_COLOR, point_size=0.03, point_shape="circle")
        self._camera_sigma = None
        cc = est.covariances.get("camera_center")
        if cc is not None and len(cc) == len(est.camera_names):
            self._camera_sigma = ellipsoid_axes(cc)
        # look at the people from above camera 0's side, close enough that they fill the view
        spread = float(np.max(np.linalg.norm(body - centre, axis=1))) if len(body) else 1.0
        d = est.w_T_c[0, 0, :3, 3] - centre
        d = d - (d @ n) * n
        d = d / (np.linalg.norm(d) + 1e-9)
        dist = 2.5 + 1.2 * spread
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.up = tuple(n)
        self.server.initial_camera.position = tuple(centre + dist * d + 0.6 * dist * n)

    @staticmethod
    def _ellipsoids(centres, half, R):
        import trimesh

        s = trimesh.creation.icosphere(subdivisions=_ELLIPSOID_SUBDIV)
        v0, f0 = np.asarray(s.vertices), np.asarray(s.faces)
        V = np.einsum("nij,nj,vj->nvi", R, half, v0) + centres[:, None]
        F = f0[None] + (np.arange(len(centres)) * len(v0))[:, None, None]
        return V.reshape(-1, 3).astype(np.float32), F.reshape(-1, 3)

    def _build_gui(self, uncertainty: bool, sigma_scale: float) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="small", show_share_button=False)
        self.slider = gui.add_slider("frame", min=0, max=max(self.T - 1, 0), step=1, initial_value=0)
        self.playing = gui.add_checkbox("play", initial_value=False)
        self.speed = gui.add_number("speed", initial_value=1.0, min=0.1, max=10.0, step=0.1)
        has_sigma = self._camera_sigma is not None or any(
            f"person{m.index}/points" in self.estimate.covariances for m in self.people)
        self.sigma = gui.add_checkbox("uncertainty (1σ)", initial_value=bool(uncertainty and has_sigma),
                                      disabled=not has_sigma,
                                      hint=None if has_sigma else "the estimate has no covariances")
        self.sigma_scale = gui.add_number("σ drawn ×", initial_value=float(sigma_scale), min=1.0, max=1000.0,
                                          step=1.0, disabled=not has_sigma,
                                          hint="draw the ellipsoids this many times larger than 1σ")
        rows = "".join(f'<div><span style="color:rgb{m.color};font-weight:bold">&#9632;</span> {m.person_id} '
                       f"({color_name(m.index)})</div>" for m in self.people)
        gui.add_html(f'<div style="font-size:0.85em">{rows}</div>')
        self.slider.on_update(lambda _: self.show_frame(int(self.slider.value)))
        self.sigma.on_update(lambda _: self._toggle_sigma())
        self.sigma_scale.on_update(lambda _: self._toggle_sigma())
        self._draw_camera_sigma()

    def _draw_camera_sigma(self) -> None:
        if self._camera_sigma is None:
            return
        half, Rs = self._camera_sigma
        est, k = self.estimate, float(self.sigma_scale.value)
        for i, name in enumerate(est.camera_names):
            if est.camera_static[i]:
                V, F = self._ellipsoids(est.w_T_c[0, i, :3, 3][None], k * half[i:i + 1], Rs[i:i + 1])
                self.server.scene.add_mesh_simple(f"/sigma/cameras/{name}", V, F, color=(60, 60, 60), opacity=0.5,
                                                  cast_shadow=False, visible=bool(self.sigma.value))

    def _toggle_sigma(self) -> None:
        self._draw_camera_sigma()
        self.show_frame(int(self.slider.value))

    def _draw_camera(self, i: int, t: int) -> None:
        k = self._intrinsics[i] if self._intrinsics else None
        fov = 2 * np.arctan2(0.5 * k.height, k.fy) if k else np.radians(60.0)
        aspect = k.width / k.height if k else 16 / 9
        P = self.estimate.w_T_c[t, i]
        self.server.scene.add_camera_frustum(
            f"/cameras/{self.estimate.camera_names[i]}", fov=float(fov), aspect=float(aspect), scale=0.3,
            color=CAMERA_COLOR, wxyz=_wxyz(P[:3, :3]), position=P[:3, 3])

    def show_frame(self, t: int) -> None:
        """Draw frame ``t`` (cameras, people, joint ellipsoids)."""
        t = int(np.clip(t, 0, self.T - 1))
        sc, est = self.server.scene, self.estimate
        with self._lock:
            for i in np.flatnonzero(~np.asarray(est.camera_static, bool)):
                self._draw_camera(int(i), t)
            for m in self.people:
                base = f"/people/{m.person_id}"
                vis = bool(m.present[t])
                j = np.arange(1, len(m.parents))
                segs = np.stack([m.joints[t, m.parents[j]], m.joints[t, j]], axis=1).astype(np.float32)
                sc.add_line_segments(f"{base}/bones", points=segs, colors=m.color, thickness=0.03, visible=vis)
                sc.add_point_cloud(f"{base}/joints", points=m.joints[t].astype(np.float32), colors=m.color,
                                   point_size=0.05, point_shape="circle", visible=vis)
                cov = est.covariances.get(f"person{m.index}/points")
                if cov is not None and cov.shape[1] in (m.joints.shape[1], m.keypoints.shape[1]):
                    centres = (m.joints if cov.shape[1] == m.joints.shape[1] else m.keypoints)[t]
                    ok = np.isfinite(cov[t]).all(axis=(1, 2))
                    show = vis and bool(self.sigma.value) and ok.any()
                    if show:
                        half, R = ellipsoid_axes(cov[t][ok])
                        V, F = self._ellipsoids(centres[ok], float(self.sigma_scale.value) * half, R)
                        sc.add_mesh_simple(f"/sigma/people/{m.person_id}", V, F, color=m.color, opacity=0.45,
                                           cast_shadow=False)
                    else:
                        sc.add_mesh_simple(f"/sigma/people/{m.person_id}", np.zeros((3, 3), np.float32),
                                           np.array([[0, 1, 2]]), visible=False)

    def _play_loop(self) -> None:
        last = time.perf_counter()
        while not self._stop.is_set():
            dt = 1.0 / (self.rate * max(float(self.speed.value), 0.1))
            self._stop.wait(max(0.0, dt - (time.perf_counter() - last)))
            last = time.perf_counter()
            if self.playing.value and self.T > 1 and not self._stop.is_set():
                self.slider.value = (int(self.slider.value) + 1) % self.T  # on_update draws it

    def stop(self) -> None:
        """Stop playback and the server."""
        self._stop.set()
        self._player.join(timeout=2.0)
        with self._quiet():
            self.server.stop()


def serve(estimate, session=None, model=None, *, host: str = "127.0.0.1", port: int = 8080,
          uncertainty: bool = False, sigma_scale: float = 1.0, verbose: bool = False) -> Viewer:
    """Start a :class:`Viewer` (returns at once; the server runs in its own threads);
    ``uncertainty`` shows the ellipsoids from the start, drawn ``sigma_scale`` × 1σ."""
    return Viewer(estimate, session, model, host=host, port=port, uncertainty=uncertainty, sigma_scale=sigma_scale,
                  verbose=verbose)
