"""Regenerate ``docs/viewer.png`` (run from the repository root; needs the extras ``viewer`` and
Debian's ``chromium``)::

    .venv/bin/python scripts/make_viewer_screenshot.py

``static4-2p`` (seed 0, 60 frames: two people, four calibrated static cameras) solved by the batch
smoother, its marginal covariances (joints and camera centres), then ``trophies-graph view
--uncertainty --screenshot``: the browser viewer in headless Chromium at frame 0, with the 1σ
ellipsoids shown 3 × larger than 1σ. The solved estimate, the session and their exports are left in ``out/viewer``.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(out=ROOT / "out" / "viewer", png=ROOT / "docs" / "viewer.png") -> Path:
    from trophies_graph import synth
    from trophies_graph.solvers.batch import solve
    from trophies_graph.solvers.marginals import BatchCovariances, covariance_arrays

    out = Path(out)
    if (out / "estimate.npz").is_file() and (out / "session").is_dir():  # solved before: only the picture
        return _screenshot(out, png)
    scene = synth.generate("static4-2p", seed=0, frames=60)
    scene.session.save(out / "session")
    res = solve(scene.session)
    est = res.estimate
    est.covariances.update(covariance_arrays(BatchCovariances(res)))
    est.save(out / "estimate.npz")
    return _screenshot(out, png)


def _screenshot(out: Path, png) -> Path:
    from trophies_graph.cli import main as cli

    code = cli(["view", str(out / "estimate.npz"), "--session", str(out / "session"), "--port", "0",
                "--uncertainty", "--sigma-scale", "3", "--screenshot", str(png), "--size", "1280", "720", "--timeout", "120"])
    if code:
        sys.exit(code)
    return Path(png)


if __name__ == "__main__":
    print(main())
