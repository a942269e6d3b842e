"""``trophies-graph online``: a session streamed as a live source would, checkpoints, resume after a kill."""

from __future__ import annotations

import numpy as np
import pytest

from trophies_graph import cli, synth
from trophies_graph.estimate import Estimate
from trophies_graph.solvers.online import OnlineEstimator


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("s")
    synth.generate("static4", seed=2, frames=60).save(folder)
    return folder / "session"


def _args(session, out, *extra):
    return ["online", str(session), "--out", str(out), "--warmup", "20", "--checkpoint-every", "10", *extra]


def _same(a: Estimate, b: Estimate):
    np.testing.assert_allclose(a.w_T_c, b.w_T_c, atol=1e-9, rtol=0)
    for p, q in zip(a.people, b.people):
        np.testing.assert_array_equal(p.present, q.present)
        np.testing.assert_allclose(p.w_T_root, q.w_T_root, atol=1e-9, rtol=0)
        np.testing.assert_allclose(p.joints, q.joints, atol=1e-9, rtol=0)


def test_online_command_streams_and_resumes_after_a_kill(session_dir, tmp_path, monkeypatch, capsys):
    """One line per second of video (30 fps: frames 30 and 60 after the warm-up line), the
    estimates and a checkpoint written; killed at frame 45, ``--resume`` continues from the
    checkpoint of frame 40 and ends with the uninterrupted run's estimates."""
    ref = tmp_path / "ref"
    assert cli.main(_args(session_dir, ref)) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any("warm-up solved" in s for s in lines)
    per_second = [s for s in lines if "latency median" in s]
    assert len(per_second) == 2 and "frame    60" in per_second[-1] and "people tracked 1" in per_second[-1]
    for name in ("online.npz", "estimate.npz", "checkpoint.npz", "summary.json"):
        assert (ref / name).exists()

    out = tmp_path / "killed"
    real = OnlineEstimator.add_frame

    def dying(self, t, *a, **kw):
        if t == 45:
            raise KeyboardInterrupt("killed")
        return real(self, t, *a, **kw)

    monkeypatch.setattr(OnlineEstimator, "add_frame", dying)
    assert cli.main(_args(session_dir, out)) == 130   # the CLI's answer to an interrupt
    monkeypatch.setattr(OnlineEstimator, "add_frame", real)
    assert OnlineEstimator.resume(out / "checkpoint.npz", synth.generate("static4", seed=2, frames=60).session.cameras
                                  ).last == 39
    capsys.readouterr()
    assert cli.main(_args(session_dir, out, "--resume")) == 0
    assert "resumed from" in capsys.readouterr().out
    for name in ("online.npz", "estimate.npz"):
        _same(Estimate.load(out / name), Estimate.load(ref / name))


def test_online_command_bad_input(session_dir, tmp_path, capsys):
    assert cli.main(_args(session_dir, tmp_path / "none", "--resume")) == 2
    assert "no checkpoint to resume from" in capsys.readouterr().err
    assert cli.main(["online", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
