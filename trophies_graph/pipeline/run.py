"""One take end to end: videos + calibration → detections → participants → session → solve → report.

:func:`run_take` writes, in ``out_dir``:

- ``detections.npz``: every detection of every camera (written first, as soon as detection ends,
  so that a later failure — or a detector crashing on one camera — never loses them);
- ``session/``: the :class:`~trophies_graph.session.Session` of the participants (what
  ``trophies-graph solve`` reads; its camera pose source is ``calibration`` or, with
  ``cameras_from_people``, ``selfcal``);
- ``estimate.npz``: the batch solve (:func:`trophies_graph.solvers.batch.solve`, through its own
  initialisation): the cameras solved as variables under a prior centred on the calibration with
  its stated error (``camera_sigma``), or frozen at it (``camera_sigma=None``,
  ``cameras="frozen"``), or, self-calibrated, under the self-calibration's prior;
- ``report.json`` and ``report.png`` (:mod:`.report`).

Stages (each with a progress bar on stderr, and its wall time in the report): ``detect``
(:func:`trophies_graph.detect.frontend.run_detectors`), ``associate``
(:func:`trophies_graph.init.participants.find_people`), ``self_calibrate`` (only with
``cameras_from_people``: :func:`trophies_graph.init.selfcal.self_calibrate` on the participants,
keeping the calibration file's intrinsics), ``solve``, ``report``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from trophies_graph.body import load_model
from trophies_graph.config import ProblemConfig
from trophies_graph.detect.frontend import run_detectors
from trophies_graph.errors import InputError
from trophies_graph.init.participants import NobodyFound, people_session
from trophies_graph.init.selfcal import SOURCE, calibrated_session, self_calibrate
from trophies_graph.io.exports import check_exports, write_exports
from trophies_graph.pipeline.report import build_report, report_figure
from trophies_graph.pipeline.uncalibrated import associate_uncalibrated
from trophies_graph.session import CameraPoses
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.storage import write_json

__all__ = ["RunOptions", "demo_data", "run_detections", "run_take"]

#: Stated one-sigma error of a calibration file's camera poses (rad, m): video cameras calibrated
#: with a motion-capture system disagree with a scene calibration by 1–3° and 5–14 cm (Pose2Sim demo).
CALIBRATION_SIGMA = (0.02, 0.05)

#: The vendored two-person demo (Pose2Sim's Demo_MultiPerson: 4 cameras × 100 frames, 60 fps).
DEMO_DIR = Path(__file__).resolve().parents[1] / "data" / "pose2sim_multiperson"


def demo_data() -> dict:
    """Paths of the vendored two-person demo: ``videos`` (4 mp4) and ``calibration`` (Qualisys)."""
    videos = [DEMO_DIR / f"cam0{i}.mp4" for i in range(1, 5)]
    missing = [str(p) for p in videos + [DEMO_DIR / "Calib.qca.txt"] if not p.is_file()]
    if missing:
        raise InputError(f"the vendored multi-person demo is incomplete (missing {', '.join(missing)}); "
                         "reinstall the package")
    return {"videos": videos, "calibration": DEMO_DIR / "Calib.qca.txt"}


@dataclass
class RunOptions:
    """How :func:`run_take` runs.

    - ``detector``: a name of :data:`trophies_graph.detect.DETECTORS` or a callable returning a
      detector; ``detector_options`` go to its constructor.
    - ``fit``: video vs calibrated image size (``exact`` or ``letterbox``); ``frames``: None, a
      slice or video frame indices; ``camera_names``: default the video file stems.
    - ``camera_sigma``: (σ_rot rad, σ_trans m), the calibration's stated error: the cameras are
      solved as variables under that prior centred on the calibration (default
      :data:`CALIBRATION_SIGMA`); None keeps them frozen at the calibration (ignored with
      ``cameras_from_people``, whose cameras are always solved).
    - ``max_people``: at most this many participants (the most observed; others are listed in the
      report's warnings); None: every participant found.
    - ``cameras_from_people``: keep only the calibration's intrinsics and estimate the camera poses,
      floor and scale from the participants.
    - ``model``: body model name or file (:func:`trophies_graph.body.load_model`); ``sigma_px``:
      the detector's keypoint noise (px) for the solve; ``max_iterations`` of the solve.
    - ``people_options``: keywords of :func:`~trophies_graph.init.participants.find_people`.
    - ``mask_stride``: pixels per person-mask cell; ``progress``: bars on stderr; ``figure``:
      write ``report.png``.
    - ``export``: formats of :func:`trophies_graph.io.write_exports` written beside the estimate
      (``units``: TRC units); the take's own videos go to the ``video`` / ``rerun`` formats when
      they show the calibrated image (``fit="exact"``).
    """

    detector: object = "mediapipe-multi"
    detector_options: dict = field(default_factory=dict)
    fit: str = "exact"
    frames: object = None
    camera_names: Sequence[str] | None = None
    max_people: int | None = None
    camera_sigma: tuple[float, float] | None = CALIBRATION_SIGMA
    cameras_from_people: bool = False
    model: str = "builtin"
    sigma_px: float = 5.0
    max_iterations: int = 30
    people_options: dict = field(default_factory=dict)
    mask_stride: int = 8
    progress: bool = True
    figure: bool = True
    export: tuple[str, ...] = ()
    units: str = "m"

    @classmethod
    def from_config(cls, run: dict, **overrides) -> "RunOptions":
        """The options of a ``[run]`` section (:data:`trophies_graph.pipeline.config.RUN_OPTIONS`
        names, as ``trophies-graph run``'s flags: ``freeze_cameras`` for ``camera_sigma=None``)."""
        run = dict(run)
        freeze = run.pop("freeze_cameras", False)
        run["export"] = tuple(run.get("export", ()))
        return cls(**run, camera_sigma=None if freeze else CALIBRATION_SIGMA, **overrides)


class _Stages:
    """Wall time per stage, and one progress bar per stage on stderr."""

    def __init__(self, progress: bool):
        self.progress = progress
        self.wall: dict[str, float] = {}
        self._t0 = time.perf_counter()

    def run(self, name: str, fn, *args, **kwargs):
        from tqdm import tqdm

        t0 = time.perf_counter()
        with tqdm(total=1, desc=name, unit="stage", disable=not self.progress, file=sys.stderr,
                  dynamic_ncols=True, bar_format="{desc}: {bar} {elapsed}") as bar:
            out = fn(*args, **kwargs)
            bar.update(1)
        self.wall[name] = time.perf_counter() - t0
        return out

    def total(self) -> float:
        return time.perf_counter() - self._t0


def _detector_options(options: RunOptions) -> dict:
    opts = dict(options.detector_options or {})
    if options.detector == "mediapipe-multi" and options.max_people is not None:
        opts.setdefault("max_people", max(4, int(options.max_people) + 2))  # room to see bystanders
    return opts


def _selfcal_session(session, model):
    """The session with the people's cameras (source ``selfcal``) and the self-calibration."""
    sc = self_calibrate(session, model)
    return calibrated_session(session, sc.w_T_c, source=SOURCE), sc


def run_take(videos: Sequence, calibration, out_dir, options: RunOptions | dict | None = None) -> dict:
    """Run one take (module docstring) and return its report (the dict written to
    ``report.json``, :func:`trophies_graph.pipeline.report.build_report`). ``options``: a
    :class:`RunOptions`, or a ``[run]`` section's dict (:meth:`RunOptions.from_config`)."""
    opts = RunOptions.from_config(options, progress=False) if isinstance(options, dict) else options or RunOptions()
    if calibration is None:
        raise InputError("run: a calibration file is required (--calibration): the people are matched across "
                         "views by the cameras' geometry (with --cameras-from-people only its intrinsics are used)")
    _check_max_people(opts.max_people)
    if opts.export:
        check_exports(opts.export, out_dir, [], [], overwrite=True)  # formats and their packages, before any work
    out = Path(out_dir)  # created by the first file written: nothing is left behind by input refused earlier
    t0 = time.perf_counter()
    raw = run_detectors(videos, opts.detector, calibration, camera_names=opts.camera_names, frames=opts.frames,
                        fit=opts.fit, mask_stride=opts.mask_stride, progress=opts.progress,
                        detector_options=_detector_options(opts), save_to=out / "detections.npz")
    return run_detections(raw, calibration, out, opts, detect_s=time.perf_counter() - t0)


def _check_max_people(n) -> None:
    if n is not None and (isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1):
        raise InputError(f"max_people (--max-people): a positive integer, got {n!r}")


def run_detections(raw, calibration, out_dir, options: RunOptions | None = None, detect_s: float = 0.0) -> dict:
    """The stages after detection (associate, self-calibrate, solve, report) on
    :class:`~trophies_graph.detect.frontend.RawDetections` — from :func:`run_take`, or from
    detections made elsewhere (e.g. OpenPose JSON through
    :func:`~trophies_graph.detect.frontend.raw_from_openpose`)."""
    opts = options or RunOptions()
    _check_max_people(opts.max_people)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = load_model(opts.model)
    st = _Stages(opts.progress)
    st._t0 -= detect_s
    st.wall["detect"] = float(detect_s)

    popts = dict(opts.people_options or {})
    popts.setdefault("fps", raw.fps)
    popts.setdefault("max_people", opts.max_people)
    selfcal = None
    if opts.cameras_from_people:
        first, _ = st.run("associate (no camera poses)", associate_uncalibrated, raw)
        _, selfcal = st.run("self_calibrate", _selfcal_session, first, model)
        raw = dataclasses.replace(raw, cameras=_with_poses(raw.cameras, selfcal.w_T_c))
    elif opts.camera_sigma is not None:
        sr, stt = (float(x) for x in opts.camera_sigma)
        if not (sr > 0 and stt > 0):
            raise InputError(f"camera_sigma: positive (σ_rot rad, σ_trans m), got {opts.camera_sigma!r}")
        src = raw.cameras[0].pose_source or "calibration"
        raw = dataclasses.replace(raw, cameras=_with_poses(raw.cameras, np.stack([c.w_T_c for c in raw.cameras]),
                                                           source=src, sigma=(sr, stt)))
    try:
        session, people = st.run("associate", people_session, raw, **popts)
    except NobodyFound as exc:
        raise NobodyFound(f"{exc}; every detection is saved in {out / 'detections.npz'}") from None
    session.save(out / "session")
    frozen = not opts.cameras_from_people and opts.camera_sigma is None
    cfg = SolverConfig(ProblemConfig(cameras="frozen" if frozen else "variable", sigma_px=float(opts.sigma_px)),
                       max_iterations=int(opts.max_iterations), progress=False)
    res = st.run("solve", solve, session, model, cfg)
    res.estimate.save(out / "estimate.npz")
    exported = None
    if opts.export:
        drawn = {"video", "rerun"} & set(opts.export)
        videos = list(raw.videos) if drawn and raw.fit == "exact" and all(raw.videos) else None
        exported = st.run("export", write_exports, res.estimate, session, list(opts.export), out, model=model,
                          overwrite=True, videos=videos, units=opts.units)

    def report():
        rep = build_report(session, res.estimate, model, raw, people, wall_s=dict(st.wall), selfcal=selfcal,
                           calibration=calibration, solve=res)
        if opts.figure:
            report_figure(out / "report.png", session, res.estimate, model, raw, people)
        return rep

    rep = st.run("report", report)
    rep["wall_s"] = {**st.wall, "total": st.total()}
    rep["outputs"] = {k: str(out / v) for k, v in (("detections", "detections.npz"), ("session", "session"),
                                                    ("estimate", "estimate.npz"), ("report", "report.json"))}
    if opts.figure:
        rep["outputs"]["figure"] = str(out / "report.png")
    if exported is not None:
        rep["outputs"]["exports"] = {f: [str(p) for p in paths] for f, paths in exported.files.items()}
        rep["warnings"] += list(exported.notes)
    write_json(out / "report.json", rep)
    return rep


def _with_poses(cameras, w_T_c, source: str = "selfcal", sigma=(0.05, 0.1)):
    """The cameras with ``w_T_c`` (C, 4, 4) as their only pose source ``source`` (metric, σ rad / m)."""
    return tuple(dataclasses.replace(c, poses=(CameraPoses(source, np.asarray(w_T_c[i]), sigma[0], sigma[1]),))
                 for i, c in enumerate(cameras))
