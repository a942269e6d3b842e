"""Bad input at every door of the command line: one line, exit code 2, no traceback, no output.

Every case runs ``trophies-graph`` as a subprocess (as a user would) on broken inputs made here
— missing, empty or corrupt files, files of the wrong kind, out-of-range options, sessions and
estimates that do not belong together — and asserts exit code 2, exactly one line on stderr of
the form ``trophies-graph COMMAND: error: ...`` naming the problem (a regular expression per
case), no traceback, and no output left behind where the command was told to write.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "pose2sim_demo"
CALIB = DATA / "calibration" / "Calib_scene.toml"
VIDEOS = DATA / "videos_single_person"


@dataclass(frozen=True)
class Case:
    name: str
    argv: tuple           # {tmp}, {session}, {estimate}, {calib}, {video} are filled in
    message: str          # regular expression the error line must match
    outputs: tuple = ()   # paths (under {tmp}) that must not exist afterwards


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A valid small session and estimate, and broken files of every kind."""
    from trophies_graph import synth

    tmp = tmp_path_factory.mktemp("bad_input")
    scene = synth.generate("static4", seed=0, frames=8)
    scene.session.save(tmp / "session")
    scene.truth.save(tmp / "estimate.npz")
    other = synth.generate("static4-2p", seed=1, frames=5)
    other.session.save(tmp / "other_session")
    other.truth.save(tmp / "other_estimate.npz")
    (tmp / "empty.npz").write_bytes(b"")
    (tmp / "garbage.npz").write_bytes(os.urandom(300))
    (tmp / "not_json").mkdir()
    (tmp / "not_json" / "manifest.json").write_text("{not json")
    shutil.copytree(tmp / "session", tmp / "truncated_session")
    kp = tmp / "truncated_session" / "keypoints.npz"
    kp.write_bytes(kp.read_bytes()[:100])
    shutil.copytree(tmp / "session", tmp / "newer_session")
    m = json.loads((tmp / "newer_session" / "manifest.json").read_text())
    m["version"] = 99
    (tmp / "newer_session" / "manifest.json").write_text(json.dumps(m))
    (tmp / "calib_bad.toml").write_text("[cam01]\nmatrix = 'x'\n")
    (tmp / "calib_garbage.toml").write_text("this is = = not toml")
    (tmp / "calib.xml.qca.txt").write_text("<calibration><cameras></cameras></calibration>")
    (tmp / "video.mp4").write_bytes(b"not a video")
    (tmp / "video2.mp4").write_bytes(b"not a video either")
    (tmp / "file.txt").write_text("a file, not a folder")
    (tmp / "nan.npy").write_bytes(b"")
    np.save(tmp / "depth.npy", np.ones((4, 5)))
    (tmp / "keypoints.json").write_text(json.dumps([{"image_id": 1, "keypoints": [1, 2]}]))
    (tmp / "alphapose.json").write_text(json.dumps([{"image_id": None, "keypoints": [0] * 78}]))
    (tmp / "no_takes" / "empty").mkdir(parents=True)
    dataclasses.replace(scene.session, uv=np.full_like(scene.session.uv, np.nan),
                        conf=np.zeros_like(scene.session.conf)).save(tmp / "nobody_session")
    for name, text in (("bad_config", "[solve\n"), ("bad_run_key", "[run]\nfps = 30\n")):
        shutil.copytree(tmp / "session", tmp / name / "take" / "session")
        (tmp / name / "Config.toml").write_text(text)
    return tmp


CASES = [
    # ----------------------------------------------------------------- solve
    Case("solve: missing session", ("solve", "{tmp}/nothing", "--out", "{tmp}/o1"), r"nothing: no such session folder",
         ("o1",)),
    Case("solve: a file, not a session", ("solve", "{tmp}/file.txt", "--out", "{tmp}/o2"), r"no such session folder",
         ("o2",)),
    Case("solve: manifest not JSON", ("solve", "{tmp}/not_json", "--out", "{tmp}/o3"), r"manifest.json: unreadable or not JSON",
         ("o3",)),
    Case("solve: truncated array file", ("solve", "{tmp}/truncated_session", "--out", "{tmp}/o4"),
         r"keypoints.npz: session array file is truncated or corrupt", ("o4",)),
    Case("solve: newer format", ("solve", "{tmp}/newer_session", "--out", "{tmp}/o5"), r"version 99 is newer", ("o5",)),
    Case("solve: negative sigma", ("solve", "{session}", "--out", "{tmp}/o6", "--sigma-px", "-1"),
         r"--sigma-px: expected a positive number, got '-1'", ("o6",)),
    Case("solve: sigma not a number", ("solve", "{session}", "--out", "{tmp}/o7", "--sigma-px", "abc"),
         r"--sigma-px: expected a positive number", ("o7",)),
    Case("solve: infinite sigma", ("solve", "{session}", "--out", "{tmp}/o8", "--sigma-px", "inf"),
         r"--sigma-px: expected a positive number", ("o8",)),
    Case("solve: unknown camera mode", ("solve", "{session}", "--out", "{tmp}/o9", "--cameras", "sometimes"),
         r"--cameras: invalid choice", ("o9",)),
    Case("solve: unknown optimizer", ("solve", "{session}", "--out", "{tmp}/o10", "--optimizer", "newton"),
         r"--optimizer: invalid choice", ("o10",)),
    Case("solve: unknown camera source", ("solve", "{session}", "--out", "{tmp}/o11", "--camera-source", "nope"),
         r"has no 'nope' pose", ("o11",)),
    Case("solve: several camera sources need a choice", ("solve", "{tmp}/other_session", "--out", "{tmp}/o11b",
                                                          "--camera-source", "slam"), r"has no 'slam' pose", ("o11b",)),
    Case("solve: unknown body model", ("solve", "{session}", "--out", "{tmp}/o12", "--model", "smpl-xxl"),
         r"unknown body model 'smpl-xxl'", ("o12",)),
    Case("solve: model file missing", ("solve", "{session}", "--out", "{tmp}/o13", "--model", "{tmp}/none.pkl"),
         r"none.pkl", ("o13",)),
    Case("solve: unknown export format", ("solve", "{session}", "--out", "{tmp}/o14", "--export", "fbx"),
         r"--export: invalid choice: 'fbx'", ("o14",)),
    Case("solve: missing --out", ("solve", "{session}"), r"the following arguments are required: --out"),
    # ----------------------------------------------------------------- synth
    Case("synth: negative seed", ("synth", "--preset", "static4", "--seed", "-3", "--out", "{tmp}/s1"),
         r"--seed: expected an integer ≥ 0, got '-3'", ("s1",)),
    Case("synth: unknown preset", ("synth", "--preset", "static5", "--out", "{tmp}/s2"), r"invalid choice: 'static5'",
         ("s2",)),
    Case("synth: zero frames", ("synth", "--preset", "static4", "--frames", "0", "--out", "{tmp}/s3"),
         r"--frames: expected a positive integer", ("s3",)),
    Case("synth: two frames", ("synth", "--preset", "static4", "--frames", "2", "--out", "{tmp}/s4"),
         r"frames: an integer ≥ 3, got 2", ("s4",)),
    Case("synth: frames not a number", ("synth", "--preset", "static4", "--frames", "many", "--out", "{tmp}/s5"),
         r"--frames: expected a positive integer", ("s5",)),
    Case("synth: out is a file", ("synth", "--preset", "static4", "--frames", "4", "--out", "{tmp}/file.txt"),
         r"file.txt"),
    # ----------------------------------------------------------------- eval
    Case("eval: missing estimate", ("eval", "{tmp}/none.npz", "{estimate}"), r"none.npz: no such"),
    Case("eval: empty estimate", ("eval", "{tmp}/empty.npz", "{estimate}"), r"empty.npz: .*truncated or corrupt"),
    Case("eval: garbage estimate", ("eval", "{tmp}/garbage.npz", "{estimate}"), r"garbage.npz: .*truncated or corrupt"),
    Case("eval: a session as estimate", ("eval", "{session}", "{estimate}"), r"no such"),
    Case("eval: estimates of different takes", ("eval", "{estimate}", "{tmp}/other_estimate.npz"), r"(camera|frame|person)"),
    # ----------------------------------------------------------------- import
    Case("import: unknown kind", ("import", "hmr9", "{tmp}/keypoints.json", "--out", "{tmp}/i1"), r"invalid choice: 'hmr9'",
         ("i1",)),
    Case("import: missing file", ("import", "coco", "{tmp}/none.json", "--calibration", "{calib}", "--out", "{tmp}/i2", "--camera", "int_cam01_img"),
         r"none.json", ("i2",)),
    Case("import: keypoints of the wrong length", ("import", "coco", "{tmp}/keypoints.json", "--calibration", "{calib}",
                                                   "--out", "{tmp}/i3", "--camera", "int_cam01_img"), r"keypoints", ("i3",)),
    Case("import: alphapose without image ids", ("import", "alphapose", "{tmp}/alphapose.json", "--calibration", "{calib}",
                                                 "--out", "{tmp}/i4", "--camera", "int_cam01_img"), r"image_id", ("i4",)),
    Case("import: calibration garbage", ("import", "coco", "{tmp}/keypoints.json", "--calibration",
                                         "{tmp}/calib_garbage.toml", "--out", "{tmp}/i5"), r"calib_garbage.toml", ("i5",)),
    Case("import: depth named after no camera", ("import", "zoedepth", "{tmp}/depth.npy", "--base", "{session}", "--out",
                                                 "{tmp}/i6"), r"file name 'depth' names no camera", ("i6",)),
    # ----------------------------------------------------------------- detect
    Case("detect: video missing", ("detect", "{tmp}/none.mp4", "{tmp}/none2.mp4", "--out", "{tmp}/d1"), r"none.mp4",
         ("d1",)),
    Case("detect: not a video", ("detect", "{tmp}/video.mp4", "{tmp}/video2.mp4", "--out", "{tmp}/d2"), r"video2?.mp4",
         ("d2",)),
    Case("detect: bad frame range", ("detect", "{video}", "--out", "{tmp}/d3", "--frames", "a:b"),
         r"--frames: expected START:STOP", ("d3",)),
    Case("detect: calibration of other cameras", ("detect", "{video}", "--out", "{tmp}/d4", "--calibration",
                                                  "{tmp}/calib.xml.qca.txt"), r"qca", ("d4",)),
    Case("detect: every participant needs a calibration", ("detect", "{video}", "--out", "{tmp}/d5", "--person", "people"),
         r"--person people: .*needs --calibration", ("d5",)),
    Case("detect: zero mask stride", ("detect", "{video}", "--out", "{tmp}/d6", "--mask-stride", "0"),
         r"--mask-stride: expected a positive integer", ("d6",)),
    Case("detect: frame step zero", ("detect", "{video}", "--out", "{tmp}/d7", "--frames", "0:10:0"),
         r"--frames: expected a positive STEP", ("d7",)),
    # ----------------------------------------------------------------- run
    Case("run: no calibration", ("run", "{video}", "--out", "{tmp}/r1"),
         r"the following arguments are required: --calibration", ("r1",)),
    Case("run: video missing", ("run", "{tmp}/none.mp4", "--calibration", "{calib}", "--out", "{tmp}/r2"), r"none.mp4",
         ("r2",)),
    Case("run: not a video", ("run", "{tmp}/video.mp4", "{tmp}/video2.mp4", "--calibration", "{calib}", "--out",
                              "{tmp}/r3"), r"video2?.mp4: cannot be opened as a video", ("r3",)),
    Case("run: calibration garbage", ("run", "{video}", "--calibration", "{tmp}/calib_garbage.toml", "--out", "{tmp}/r4"),
         r"calib_garbage.toml", ("r4",)),
    Case("run: calibration without cameras", ("run", "{video}", "--calibration", "{tmp}/calib.xml.qca.txt", "--out",
                                              "{tmp}/r5"), r"qca", ("r5",)),
    Case("run: zero people", ("run", "{video}", "--calibration", "{calib}", "--out", "{tmp}/r6", "--max-people", "0"),
         r"--max-people: expected a positive integer, got '0'", ("r6",)),
    Case("run: unknown detector", ("run", "{video}", "--calibration", "{calib}", "--out", "{tmp}/r7", "--detector", "yolo"),
         r"--detector: invalid choice: 'yolo'", ("r7",)),
    Case("run: unknown export format", ("run", "{video}", "--calibration", "{calib}", "--out", "{tmp}/r8", "--export",
                                        "fbx"), r"--export: invalid choice: 'fbx'", ("r8",)),
    Case("run: negative sigma", ("run", "{video}", "--calibration", "{calib}", "--out", "{tmp}/r9", "--sigma-px", "-2"),
         r"--sigma-px: expected a positive number", ("r9",)),
    Case("run: bad frame range", ("run", "{video}", "--calibration", "{calib}", "--out", "{tmp}/r10", "--frames", "5"),
         r"--frames: expected START:STOP", ("r10",)),
    # ----------------------------------------------------------------- batch
    Case("batch: missing root", ("batch", "{tmp}/nowhere"), r"nowhere: no such folder"),
    Case("batch: no takes", ("batch", "{tmp}/no_takes"), r"no takes found"),
    Case("batch: bad Config.toml", ("batch", "{tmp}/bad_config"), r"Config.toml: not valid TOML"),
    Case("batch: unknown [run] key", ("batch", "{tmp}/bad_run_key"), r"\[run\] fps: unknown key"),
    Case("batch: zero jobs", ("batch", "{tmp}/bad_config", "--jobs", "0"), r"--jobs: expected a positive integer"),
    # ----------------------------------------------------------------- online
    Case("online: missing session", ("online", "{tmp}/nothing", "--out", "{tmp}/on1"), r"nothing: no such session folder",
         ("on1",)),
    Case("online: zero checkpoint interval", ("online", "{session}", "--out", "{tmp}/on2", "--checkpoint-every", "0"),
         r"--checkpoint-every: expected a positive integer, got '0'", ("on2",)),
    Case("online: nobody in the session", ("online", "{tmp}/nobody_session", "--out", "{tmp}/on3"),
         r"nobody seen by two cameras in any of its 8 frames", ("on3",)),
    # ----------------------------------------------------------------- export / view
    Case("export: unknown format", ("export", "{estimate}", "--format", "fbx", "--out", "{tmp}/e1"),
         r"invalid choice: 'fbx'", ("e1",)),
    Case("export: missing estimate", ("export", "{tmp}/none.npz", "--format", "trc", "--out", "{tmp}/e2"), r"none.npz",
         ("e2",)),
    Case("export: session of another take", ("export", "{estimate}", "--session", "{tmp}/other_session", "--format", "trc",
                                             "--out", "{tmp}/e3"), r"(camera|people|person|frame)", ("e3",)),
    Case("export: video without session", ("export", "{estimate}", "--format", "video", "--out", "{tmp}/e4"),
         r"session", ("e4",)),
    Case("view: missing estimate", ("view", "{tmp}/none.npz"), r"none.npz"),
    Case("view: bad port", ("view", "{estimate}", "--port", "http"), r"--port"),
    # ----------------------------------------------------------------- bench and the command itself
    Case("bench: unknown benchmark", ("bench", "nope"), r"invalid choice: 'nope'"),
    Case("bench: option the benchmark lacks", ("bench", "synth", "--quick", "--row", "full"),
         r"--row is not an option of this benchmark"),
    Case("bench: zero jobs", ("bench", "ablation", "--jobs", "0"), r"--jobs: expected a positive integer"),
    Case("no command", (), r"the following arguments are required: command"),
    Case("unknown command", ("reconstruct",), r"invalid choice: 'reconstruct'"),
    Case("demo: negative seed", ("demo", "--seed", "-1", "--out", "{tmp}/dm"), r"--seed: expected an integer ≥ 0", ("dm",)),
]


def _run(case: Case, files: Path):
    fill = {"tmp": str(files), "session": str(files / "session"), "estimate": str(files / "estimate.npz"),
            "calib": str(CALIB), "video": str(VIDEOS / "cam01.mp4")}
    argv = [a.format(**fill) for a in case.argv]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run([sys.executable, "-m", "trophies_graph.cli", *argv], capture_output=True, text=True,
                          timeout=300, cwd=files, env=env)


@pytest.fixture(scope="module")
def results(files):
    with ThreadPoolExecutor(max_workers=3) as pool:
        return dict(zip([c.name for c in CASES], pool.map(lambda c: _run(c, files), CASES)))


def test_the_corpus_is_large():
    assert len(CASES) >= 60 and len({c.name for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_one_line_exit_2_no_traceback_no_output(case, files, results):
    proc = results[case.name]
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, f"exit {proc.returncode}; stderr:\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr and len(err) == 1, proc.stderr[-3000:]
    assert re.match(r"trophies-graph( \w+)?: error: ", err[0]), err[0]
    assert re.search(case.message, err[0]), f"{case.message!r} not in {err[0]!r}"
    for out in case.outputs:
        assert not (files / out).exists(), f"{out} was left behind"
