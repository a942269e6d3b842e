"""Batch runs over a folder of takes: configuration, discovery, skipping, faults, engines."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from trophies_graph import cli
from trophies_graph.errors import InputError, MissingExtraError
from trophies_graph.pipeline import config as C
from trophies_graph.pipeline import takes as TK
from trophies_graph.pipeline.batch import ENTRY_KEYS, REPORT_NAME, make_engine, plan, run_batch

FRAMES = 20
SEEDS = (0, 1, 2)


# ====================================================================== fixtures and helpers
@pytest.fixture(scope="module")
def takes_src(tmp_path_factory):
    """Three synthetic static4 takes (seeds 0–2, 20 frames) in the layout `synth --out D` writes."""
    from trophies_graph import synth

    src = tmp_path_factory.mktemp("takes")
    for s in SEEDS:
        synth.generate("static4", seed=s, frames=FRAMES).save(src / f"take{s}")
    return src


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _estimate_arrays(path: Path) -> dict:
    with np.load(path) as d:
        return {k: d[k] for k in d.files if k != "meta"}


def _max_diff(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float(np.max(np.abs(a[k].astype(float) - b[k].astype(float)))) if a[k].size else 0.0 for k in a)


def _by_path(report: dict) -> dict:
    return {e["path"]: e for e in report["takes"]}


@pytest.fixture(scope="module")
def pool1():
    """A pool of one worker, kept up across the tests of this module (workers start once)."""
    from trophies_graph.pipeline.engines import LocalPool

    pool = LocalPool(1)
    yield pool
    pool.close()


@pytest.fixture(scope="module")
def serial(takes_src, tmp_path_factory, pool1):
    """The takes plus a corrupt one, run by a pool of one worker (the serial reference)."""
    root = _copy(takes_src, tmp_path_factory.mktemp("serial") / "root")
    bad = root / "corrupt" / "session"
    bad.mkdir(parents=True)
    (bad / "manifest.json").write_text("{ not json")
    run = run_batch(root, engine=pool1, progress=False)
    estimates = {f"take{s}": _estimate_arrays(root / f"take{s}" / "solve" / "estimate.npz") for s in SEEDS}
    return root, run, estimates


def _kill_first_worker(root: Path, done: threading.Event, killed: list):
    """Kill (SIGKILL) the process of the first take that starts under ``root``, mid-take."""
    while not done.is_set():
        markers = sorted(root.glob("*/solve/.attempts/*.json"))
        for m in markers:
            try:
                info = json.loads(m.read_text())
            except (OSError, ValueError):
                continue
            os.kill(info["pid"], signal.SIGKILL)
            killed.append((m.parent.parent.parent.name, info["pid"]))
            return
        time.sleep(0.01)


def _run_with_a_kill(root: Path, **kw):
    done, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_first_worker, args=(root, done, killed), daemon=True)
    killer.start()
    try:
        run = run_batch(root, progress=False, **kw)
    finally:
        done.set()
        killer.join(5)
    return run, killed


def _assert_killed_run(run, killed, root, serial_estimates):
    assert len(killed) == 1, "the test did not kill a worker"
    entries = _by_path(run.report)
    assert all(e["status"] == "ok" for e in entries.values()), entries
    victim = killed[0][0]
    assert entries[victim]["retries"] == 1
    assert all(e["retries"] == 0 for p, e in entries.items() if p != victim)
    assert run.report["totals"]["retries"] == 1
    for name, ref in serial_estimates.items():
        assert _max_diff(_estimate_arrays(root / name / "solve" / "estimate.npz"), ref) <= 1e-9, name
    assert not list(root.glob("*/solve/.attempts"))  # markers cleaned up


# ====================================================================== configuration
def test_config_keys_are_the_solve_options():
    """Every `trophies-graph solve` option is a [solve] key, with the same default and choices."""
    parser = cli.build_parser("solve")
    sub = next(a for a in parser._actions if a.dest == "command")
    solve = sub.choices["solve"]
    # --out and --overwrite have no key (a take owns its output folder); --export FORMAT... is `export`
    options = {("export" if a.dest == "formats" else a.dest): a for a in solve._actions
               if a.option_strings and a.dest not in ("help", "out", "overwrite")}
    assert set(options) == set(C.SOLVE_OPTIONS)
    for name, action in options.items():
        opt = C.SOLVE_OPTIONS[name]
        assert action.default == opt.default or (action.default is None and opt.default == []), name
        if action.choices is not None:
            assert tuple(action.choices) == opt.choices, name


def test_config_nearest_file_wins_key_by_key(tmp_path):
    (tmp_path / "a" / "t").mkdir(parents=True)
    (tmp_path / "Config.toml").write_text('[solve]\nsigma_px = 3\noptimizer = "dogleg"\n')
    (tmp_path / "a" / "Config.toml").write_text("[solve]\nsigma_px = 4.5\n")
    (tmp_path / "a" / "t" / "Config.toml").write_text("[solve]\nper_frame = true\n")
    cfg, sources = C.ConfigResolver(tmp_path).resolve(tmp_path / "a" / "t")
    assert cfg["solve"] == {"model": "builtin", "cameras": "variable", "per_frame": True, "optimizer": "dogleg",
                            "sigma_px": 4.5, "camera_source": None, "export": [], "videos": [], "frame": None,
                            "units": "m", "keypoint_offsets": "auto", "displacements": "auto"}
    assert sources["solve.sigma_px"] == str(tmp_path / "a" / "Config.toml")
    assert sources["solve.optimizer"] == str(tmp_path / "Config.toml")
    assert "solve.model" not in sources
    other, _ = C.ConfigResolver(tmp_path).resolve(tmp_path)
    assert other["solve"]["sigma_px"] == 3.0 and other["solve"]["per_frame"] is False
    model, scfg = C.solver_settings(cfg["solve"])
    assert model == "builtin" and scfg.optimizer == "dogleg" and scfg.problem.sigma_px == 4.5
    assert scfg.problem.per_frame and scfg.problem.cameras == "frozen" and not scfg.progress


@pytest.mark.parametrize("text, words", [
    ("[solve]\nsigma = 2.0\n", ["[solve] sigma", "unknown key", "sigma_px"]),
    ("[solve]\nsigma_px = \"2\"\n", ["[solve] sigma_px", "expected a number", "'2'"]),
    ("[solve]\nper_frame = 1\n", ["[solve] per_frame", "true or false"]),
    ("[solve]\nsigma_px = -1.0\n", ["[solve] sigma_px", "> 0"]),
    ("[solve]\nexport = [\"trc\", \"obj\"]\n", ["[solve] export", "'obj'", "'bvh'"]),
    ("[solve]\nexport = \"trc\"\n", ["[solve] export", "a list of strings"]),
    ("[solve]\nvideos = [\"cam9.mp4\"]\n", ["[solve] videos", "cam9.mp4", "not found"]),
    ("[solve]\ncameras = \"moving\"\n", ["[solve] cameras", "'moving'", "'frozen'"]),
    ("[solver]\nsigma_px = 2.0\n", ["unknown section or key 'solver'", "[solve]"]),
    ("sigma_px = 2.0\n", ["'sigma_px'", "[solve] has a key 'sigma_px'"]),
    ("[solve]\nmodel = \"missing.pkl\"\n", ["[solve] model", "missing.pkl", "not found"]),
    ("[solve\n", ["not valid TOML"]),
    ("[run]\nfps = 30\n", ["[run] fps: unknown key", "detector", "max_people"]),
    ("[run]\nmax_people = 0\n", ["[run] max_people", "> 0"]),
    ("[run]\ndetector = \"openpose\"\n", ["[run] detector", "'openpose'", "'mediapipe-multi'"]),
])
def test_config_errors_name_file_and_key(tmp_path, text, words):
    path = tmp_path / "Config.toml"
    path.write_text(text)
    with pytest.raises(InputError) as err:
        C.read_config(path)
    for w in [str(path), *words]:
        assert w in str(err.value), (w, str(err.value))


def test_model_file_is_relative_to_its_config_and_an_input(tmp_path):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "body.npz").write_bytes(b"x")
    (tmp_path / "t" / "session").mkdir(parents=True)
    (tmp_path / "t" / "session" / "manifest.json").write_text("{}")
    (tmp_path / "Config.toml").write_text('[solve]\nmodel = "models/body.npz"\n')
    cfg, _ = C.ConfigResolver(tmp_path).resolve(tmp_path / "t")
    assert cfg["solve"]["model"] == str((tmp_path / "models" / "body.npz").resolve())
    take = TK.discover(tmp_path)[0]
    fp1, inputs = TK.fingerprint(take, cfg)
    assert str((tmp_path / "models" / "body.npz").resolve()) in inputs
    (tmp_path / "models" / "body.npz").write_bytes(b"y")
    assert TK.fingerprint(take, cfg)[0] != fp1


def test_bad_config_stops_the_batch_before_anything_runs(takes_src, tmp_path):
    root = _copy(takes_src, tmp_path / "root")
    (root / "take1" / "Config.toml").write_text("[solve]\nsigma_px = true\n")
    with pytest.raises(InputError) as err:
        run_batch(root, jobs=1, progress=False)
    assert str(root / "take1" / "Config.toml") in str(err.value) and "sigma_px" in str(err.value)
    assert not list(root.glob("*/solve")) and not (root / REPORT_NAME).exists()


# ====================================================================== discovery
def _fake_session(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "manifest.json").write_text("{}")
    return folder


def test_discovery_layouts(tmp_path):
    _fake_session(tmp_path / "synth_layout" / "session")
    (tmp_path / "synth_layout" / "truth.npz").write_bytes(b"t")
    _fake_session(tmp_path / "group" / "bare")                     # a session folder as the take
    _fake_session(tmp_path / "synth_layout" / "solve" / "x")       # inside a take's output: not a take
    _fake_session(tmp_path / ".hidden" / "session")
    video = tmp_path / "group" / "trial"
    (video / "videos").mkdir(parents=True)
    for n in ("cam01.mp4", "cam02.MP4"):
        (video / "videos" / n).write_bytes(b"v")
    (tmp_path / "group" / "calibration").mkdir()
    (tmp_path / "group" / "calibration" / "Calib_scene.toml").write_text("")
    two = tmp_path / "two_calibs"
    two.mkdir()
    (two / "cam01.avi").write_bytes(b"v")
    (two / "Calib_a.toml").write_text("")
    (two / "calib_b.qca.txt").write_text("")
    both = tmp_path / "both"                                        # session + videos: a session take
    _fake_session(both / "session")
    (both / "cam01.mp4").write_bytes(b"v")
    (both / "Calib.toml").write_text("")

    found = {t.rel: t for t in TK.discover(tmp_path)}
    assert set(found) == {"synth_layout", "group/bare", "group/trial", "two_calibs", "both"}
    s = found["synth_layout"]
    assert s.kind == "session" and s.session == tmp_path / "synth_layout" / "session"
    assert s.truth == tmp_path / "synth_layout" / "truth.npz" and s.out_dir == tmp_path / "synth_layout" / "solve"
    assert found["group/bare"].out_dir == tmp_path / "group" / "bare" / "solve" and found["group/bare"].truth is None
    v = found["group/trial"]
    assert v.kind == "video" and [p.name for p in v.videos] == ["cam01.mp4", "cam02.MP4"]
    assert v.calibration == tmp_path / "group" / "calibration" / "Calib_scene.toml" and v.problem is None
    assert v.out_dir == video / "run"
    assert "several calibration files" in found["two_calibs"].problem
    assert found["both"].kind == "session"
    assert [p.name for p in s.input_files()] == ["manifest.json", "truth.npz"]


def test_plan_config_chain_reaches_the_session_folder(tmp_path):
    _fake_session(tmp_path / "d" / "session")
    (tmp_path / "Config.toml").write_text('[solve]\noptimizer = "dogleg"\n')
    (tmp_path / "d" / "session" / "Config.toml").write_text("[solve]\nsigma_px = 5.0\n")
    _, entries, (task,) = plan(tmp_path)
    assert task["config"]["solve"]["sigma_px"] == 5.0 and task["config"]["solve"]["optimizer"] == "dogleg"
    assert "session/Config.toml" not in task["inputs"] and "session/manifest.json" in task["inputs"]


def test_a_video_take_that_cannot_be_read_fails_alone_naming_the_file(tmp_path):
    (tmp_path / "trial").mkdir()
    (tmp_path / "trial" / "cam01.mp4").write_bytes(b"v")
    (tmp_path / "trial" / "cam02.mp4").write_bytes(b"v")
    (tmp_path / "trial" / "Calib.toml").write_text("")
    run = run_batch(tmp_path, jobs=1, progress=False)
    (entry,) = run.report["takes"]
    assert entry["status"] == "failed" and "cam01.mp4: cannot be opened as a video" in entry["error"], entry


def test_run_options_are_the_run_flags():
    """Every [run] key is a flag of `trophies-graph run` with the same default."""
    parser = cli.build_parser("run")
    args = parser.parse_args(["run", "v.mp4", "--calibration", "c.toml", "--out", "o"])
    for name, opt in C.RUN_OPTIONS.items():
        value = args.formats or [] if name == "export" else getattr(args, name)
        assert value == opt.default, (name, value, opt.default)
    from trophies_graph.pipeline.run import RunOptions

    ro = RunOptions.from_config({"max_people": 2, "freeze_cameras": True, "export": ["trc"]})
    assert ro.max_people == 2 and ro.camera_sigma is None and ro.export == ("trc",)


def test_no_takes_is_an_error(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no takes found"):
        run_batch(tmp_path, jobs=1, progress=False)
    with pytest.raises(InputError, match="no such folder"):
        run_batch(tmp_path / "missing", jobs=1, progress=False)
    assert cli.main(["batch", str(tmp_path), "--no-progress"]) == 2


def test_two_takes_writing_one_output_is_an_error(tmp_path):
    _fake_session(tmp_path / "a" / "session")
    os.symlink(tmp_path / "a", tmp_path / "b")
    with pytest.raises(InputError) as err:
        run_batch(tmp_path, jobs=1, progress=False)
    msg = str(err.value)
    assert "'a'" in msg and "'b'" in msg and str((tmp_path / "a" / "solve").resolve()) in msg
    assert not (tmp_path / "a" / "solve").exists()


def test_a_symlink_loop_is_entered_once(tmp_path):
    _fake_session(tmp_path / "a" / "session")
    os.symlink(tmp_path, tmp_path / "a" / "loop")
    assert [t.rel for t in TK.discover(tmp_path)] == ["a"]


# ====================================================================== serial runs: report, skip, re-run
def test_serial_batch_report_and_outputs(serial, tmp_path):
    root, run, estimates = serial
    report = json.loads((root / REPORT_NAME).read_text())
    assert set(report) == {"takes", "totals", "engine"}
    assert [e["path"] for e in report["takes"]] == ["corrupt", "take0", "take1", "take2"]
    for e in report["takes"]:
        assert tuple(e) == ENTRY_KEYS
    entries = _by_path(report)
    bad = entries["corrupt"]
    assert bad["status"] == "failed" and str(root / "corrupt" / "session" / "manifest.json") in bad["error"]
    for s in SEEDS:
        e = entries[f"take{s}"]
        assert e["status"] == "ok" and e["error"] is None and e["retries"] == 0
        assert e["people"] == 1 and e["frames"] == FRAMES and 0.5 < e["reproj_median_px"] < 5.0
        assert e["metrics"]["w_mpjpe_mm"] < 50.0 and e["wall_s"] > 0
        out = root / f"take{s}" / "solve"
        assert {p.name for p in out.iterdir()} == {"estimate.npz", "residuals.json", "metrics.json", "take.json", "log.txt"}
        assert json.loads((out / "metrics.json").read_text())["w_mpjpe_mm"] == pytest.approx(e["metrics"]["w_mpjpe_mm"])
    t = report["totals"]
    assert (t["takes"], t["ok"], t["failed"], t["skipped"], t["retries"]) == (4, 3, 1, 0, 0)
    assert report["engine"]["name"] == "pool" and report["engine"]["workers"] == 1
    assert t["peak_rss_mb"] > 50

    # the batch solves a take exactly as `trophies-graph solve` does
    assert cli.main(["solve", str(root / "take0" / "session"), "--out", str(tmp_path / "solo")]) == 0
    assert _max_diff(_estimate_arrays(tmp_path / "solo" / "estimate.npz"), estimates["take0"]) <= 1e-9


def test_rerun_skips_done_retries_failed_and_reruns_changed_takes(serial, takes_src, pool1, capsys):
    root, first, _ = serial
    # all done: skipped (with the metrics of the run that made them); the failed take is retried
    with pytest.raises(SystemExit) as exit_:
        cli.main(["batch", str(root), "--jobs", "1", "--no-progress"])
    assert exit_.value.code == 1  # a take failed
    out = capsys.readouterr().out
    assert "totals: 4 takes — 0 ok, 1 failed, 3 skipped" in out and "corrupt" in out
    report = json.loads((root / REPORT_NAME).read_text())
    entries = _by_path(report)
    assert entries["corrupt"]["status"] == "failed" and entries["corrupt"]["retries"] == 0
    assert [entries[f"take{s}"]["status"] for s in SEEDS] == ["skipped"] * 3
    assert entries["take0"]["metrics"] == _by_path(first.report)["take0"]["metrics"]
    shutil.rmtree(root / "corrupt")
    # a batch stopped after a take's record but before its attempt markers were cleared: the
    # re-run skips the take and removes the stale markers
    stale = root / "take0" / "solve" / ".attempts"
    stale.mkdir(parents=True, exist_ok=True)
    (stale / "old-run.1.2.json").write_text("{}")
    assert cli.main(["batch", str(root), "--no-progress"]) == 0
    assert "3 skipped" in capsys.readouterr().out
    assert not stale.exists()

    # one input file changed: only that take re-runs
    from trophies_graph import synth

    synth.generate("static4", seed=7, frames=FRAMES).session.save(root / "take1" / "session")
    run = run_batch(root, engine=pool1, progress=False)
    assert {e["path"]: e["status"] for e in run.report["takes"]} == {"take0": "skipped", "take1": "ok", "take2": "skipped"}

    # a key changed in a take's Config.toml, and an estimate cut short (as by a kill mid-write):
    # those two re-run, the other is skipped
    (root / "take2" / "Config.toml").write_text('[solve]\nsigma_px = 3.0\nexport = ["trc"]\n')
    est = root / "take0" / "solve" / "estimate.npz"
    est.write_bytes(est.read_bytes()[:1000])
    run = run_batch(root, engine=pool1, progress=False)
    assert {e["path"]: e["status"] for e in run.report["takes"]} == {"take0": "ok", "take1": "skipped", "take2": "ok"}
    rec = json.loads((root / "take2" / "solve" / "take.json").read_text())
    assert rec["config"]["solve"]["sigma_px"] == 3.0 and rec["config"]["solve"]["export"] == ["trc"]
    trc = [n for n in rec["outputs"] if n.endswith(".trc")]  # the export is an output the record vouches for
    assert len(trc) == 1 and (root / "take2" / "solve" / trc[0]).read_text().startswith("PathFileType")
    assert rec["config_sources"]["solve.sigma_px"] == str(root / "take2" / "Config.toml")

    # a comment in a Config.toml does not change the effective configuration: still skipped
    with open(root / "take2" / "Config.toml", "a") as f:
        f.write("# noise from the lab's notes\n")
    _, entries, tasks = plan(root)
    assert tasks == [] and all(e["status"] == "skipped" for e in entries)
    # --overwrite re-runs everything
    _, _, tasks = plan(root, overwrite=True)
    assert sorted(t["path"] for t in tasks) == ["take0", "take1", "take2"]


def test_a_take_over_the_timeout_fails_and_others_go_on(takes_src, tmp_path, pool1):
    root = tmp_path / "root"
    for s in (0, 1):
        shutil.copytree(takes_src / f"take{s}", root / f"take{s}")
    (root / "Config.toml").write_text("[solve]\nper_frame = true\n")  # 20 solves: well over the timeout
    run = run_batch(root, engine=pool1, timeout=0.05, progress=False)
    entries = _by_path(run.report)
    for e in entries.values():
        assert e["status"] == "failed" and e["error"].startswith("timeout: still running after 0.05 s")
    assert not (root / "take0" / "solve" / "take.json").exists()


# ====================================================================== killed workers
def test_pool_worker_killed_mid_take(serial, takes_src, tmp_path):
    root = _copy(takes_src, tmp_path / "root")
    run, killed = _run_with_a_kill(root, jobs=2)
    _assert_killed_run(run, killed, root, serial[2])
    assert run.report["engine"]["workers"] == 2


def test_dask_local_cluster_worker_killed_mid_take_and_timeout(serial, takes_src, tmp_path):
    pytest.importorskip("distributed")
    from trophies_graph.pipeline.engines import DaskEngine

    engine = DaskEngine(local_workers=2)
    try:
        root = _copy(takes_src, tmp_path / "root")
        run, killed = _run_with_a_kill(root, engine=engine)
        _assert_killed_run(run, killed, root, serial[2])
        assert run.report["engine"]["name"] == "dask"
        # the same cluster: a take over --timeout is stopped, recorded failed; the cluster goes on
        small = tmp_path / "small"
        shutil.copytree(takes_src / "take0", small / "take0")
        (small / "Config.toml").write_text("[solve]\nper_frame = true\n")
        run = run_batch(small, engine=engine, timeout=0.05, progress=False)
        (e,) = run.report["takes"]
        assert e["status"] == "failed" and e["error"].startswith("timeout") and "worker was stopped" in e["error"]
        assert not (small / "take0" / "solve" / "take.json").exists()
    finally:
        engine.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_scheduler_that_does_not_answer(takes_src, tmp_path):
    pytest.importorskip("distributed")
    root = tmp_path / "root"
    shutil.copytree(takes_src / "take0", root / "take0")
    silent = socket.socket()  # accepts connections, never says a word
    silent.bind(("127.0.0.1", 0))
    silent.listen()
    try:
        for address in (f"tcp://127.0.0.1:{_free_port()}", f"tcp://127.0.0.1:{silent.getsockname()[1]}"):
            t0 = time.monotonic()
            with pytest.raises(InputError) as err:
                run_batch(root, scheduler=address, progress=False)
            assert time.monotonic() - t0 < 10.0, address
            assert address in str(err.value) and "no Dask scheduler answered" in str(err.value)
            assert "nothing was started" in str(err.value)
    finally:
        silent.close()
    assert not (root / "take0" / "solve").exists() and not (root / REPORT_NAME).exists()
    with pytest.raises(InputError, match="tcp://HOST:PORT"):
        make_engine(scheduler="localhost")


def test_dask_missing_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` now fails
    for kw in ({"dask_local": 2}, {"scheduler": "tcp://127.0.0.1:8786"}):
        with pytest.raises(MissingExtraError) as err:
            make_engine(**kw)
        assert "pip install 'trophies-graph[cluster]'" in str(err.value) and "'distributed'" in str(err.value)


def test_engine_choice_errors():
    with pytest.raises(InputError, match="choose one engine"):
        make_engine(jobs=2, dask_local=2)
    with pytest.raises(InputError, match="--jobs"):
        make_engine(jobs=0)
    with pytest.raises(InputError, match="--timeout"):
        run_batch(".", jobs=1, timeout=-1)
