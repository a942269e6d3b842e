"""The browser viewer as a person sees it: served on a free local port, opened in headless
Chromium (Debian's ``chromium``), screenshot until the person is drawn (bounded: 90 s), checked
for drawn pixels where the 3D canvas is, then the server is shut down and its port closed."""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import export_fixture as ef  # noqa: E402

BROWSER_TIMEOUT_S = 90.0  # software WebGL on a loaded 2-core machine; typically 10–20 s


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_viewer_draws_in_headless_chromium(tmp_path):
    pytest.importorskip("viser", reason="viser not installed (pip install 'trophies-graph[viewer]')")
    from trophies_graph.viz.headless import find_chromium

    if find_chromium() is None:
        pytest.skip("Chromium not installed (apt-get install chromium; make test installs it where apt can)")
    from trophies_graph.viz.command import HIDE_NOTIFICATIONS_CSS, canvas_drawn
    from trophies_graph.viz.headless import screenshot_when
    from trophies_graph.viz.viewer import serve

    est, session = ef.scene()
    viewer = serve(est, session, port=0)
    port = viewer.port
    try:
        assert viewer.host == "127.0.0.1" and _port_open(port)
        color = viewer.people[0].color
        png = tmp_path / "viewer.png"
        img, drawn_s = screenshot_when(viewer.url, lambda im: canvas_drawn(im, color), size=(960, 540),
                                       timeout=BROWSER_TIMEOUT_S, out_png=png, css=HIDE_NOTIFICATIONS_CSS)
        assert drawn_s is not None, f"the person was not drawn within {BROWSER_TIMEOUT_S:.0f} s"
        assert img.shape == (540, 960, 3) and png.is_file()
        H, W = img.shape[:2]
        centre = img[H // 4: 3 * H // 4, W // 4: 3 * W // 4].astype(int)
        background = np.array([255, 255, 255])
        drawn = np.abs(centre - background).sum(axis=-1) > 60
        assert drawn.mean() > 0.01  # grid, cameras, scene points, the person
        assert canvas_drawn(img, color)
        assert not canvas_drawn(np.full_like(img, 255), color)  # a blank page would not pass
        viewer.show_frame(est.n_frames - 1)  # the timeline moves without error
    finally:
        viewer.stop()
    t0 = time.monotonic()
    while _port_open(port) and time.monotonic() - t0 < 5.0:
        time.sleep(0.1)
    assert not _port_open(port)


def test_view_command_errors(tmp_path, capsys):
    from trophies_graph.cli import main

    assert main(["view", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz" in capsys.readouterr().err
