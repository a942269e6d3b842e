"""``trophies-graph view ESTIMATE [--session S] [--port P]``: the browser viewer
(:mod:`trophies_graph.viz.viewer`), or one headless screenshot of it (``--screenshot PNG``)."""

from __future__ import annotations

import argparse
import time

import numpy as np

from trophies_graph.estimate import Estimate
from trophies_graph.session import Session
from trophies_graph.viz.headless import screenshot_when
from trophies_graph.viz.viewer import serve

__all__ = ["HIDE_NOTIFICATIONS_CSS", "add_arguments", "run", "canvas_drawn"]

#: Hides the viewer page's pop-up notifications (viser warns about software WebGL) in screenshots.
HIDE_NOTIFICATIONS_CSS = ".mantine-Notifications-root { display: none !important; }"


def canvas_drawn(img: np.ndarray, color, *, min_pixels: int = 60, tol: int = 60) -> bool:
    """True when the centre of a viewer screenshot (RGB, the middle half in each direction, where
    the viewer looks at the people) holds ≥ ``min_pixels`` pixels within ``tol`` (sum of |ΔRGB|)
    of ``color``: the people were drawn, not only the page."""
    H, W = img.shape[:2]
    centre = img[H // 4: 3 * H // 4, W // 4: 3 * W // 4].astype(np.int64)
    return int((np.abs(centre - np.asarray(color)).sum(axis=-1) <= tol).sum()) >= min_pixels


def run(args) -> None:
    estimate = Estimate.load(args.estimate)
    session = None
    if args.session:
        session = Session.load(args.session)
    viewer = serve(estimate, session, args.model, host=args.host, port=args.port, uncertainty=args.uncertainty,
                   sigma_scale=args.sigma_scale)
    try:
        if args.screenshot:
            color = viewer.people[0].color if viewer.people else (60, 60, 60)
            w, h = args.size
            _, secs = screenshot_when(viewer.url, lambda im: canvas_drawn(im, color), size=(w, h),
                                      timeout=args.timeout, out_png=args.screenshot, css=HIDE_NOTIFICATIONS_CSS)
            state = f"drawn after {secs:.1f} s" if secs is not None else f"not drawn within {args.timeout:g} s"
            print(f"wrote {args.screenshot} ({state})")
            return
        print(f"viewer at {viewer.url} (Ctrl-C to stop)")
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``view`` command's options."""
    p.add_argument("estimate", metavar="ESTIMATE", help="estimate.npz (from solve)")
    p.add_argument("--session", metavar="SESSION", help="the session it was solved from (camera intrinsics)")
    p.add_argument("--model", help="body model the estimate was made with (default: the one it names)")
    p.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--uncertainty", action="store_true", help="show the 1σ ellipsoids from the start")
    p.add_argument("--sigma-scale", type=float, default=1.0, metavar="K",
                   help="draw the ellipsoids K × 1σ (default 1; joints' σ are millimetres)")
    p.add_argument("--screenshot", metavar="PNG", help="take one headless-Chromium screenshot, then exit")
    p.add_argument("--size", type=int, nargs=2, default=(1280, 720), metavar=("W", "H"), help="screenshot size")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the screenshot to draw")
