"""SIGKILL at random moments of the commands users chain: no partial file under its real name,
no complete data lost, and the command run again finishes with the result of an uninterrupted run.

For ``solve --export trc smpl``, ``export --format trc bvh gltf smpl c3d``, ``run`` (the vendored
two-person videos, a few frames) and ``batch --jobs 1`` (three synthetic takes), the command
runs once to completion as a subprocess — its duration D and its complete outputs, the *new*
ones — then N more times, each into a fresh folder that already holds the complete output of an
earlier run of the same command on other input (the *old* ones), and is killed with SIGKILL (its
whole process group, the batch's workers too: a power loss) at a moment of the run
(:func:`kill_moments`: half at times spread over the run, half while a given output is being
written). After each kill:

- every output under its real name reads with its real reader (``Estimate.load``,
  ``Session.load``, ``json.loads``, ``read_trc``, pybvh, pygltflib, ezc3d, ``storage.load_npz``,
  PIL) and is the old or the new complete file (run timings and folder names left out);
- the outputs a command writes in order (solve: ``residuals.json``, ``estimate.npz``, the
  exports; run: ``detections.npz``, ``session/``, ``estimate.npz``, ``report.png``,
  ``report.json``; a batch take: ``residuals.json``, ``estimate.npz``, ``metrics.json``,
  ``take.json``, take after take, then ``batch_report.json``) are new up to some point and old
  after it: a new ``estimate.npz`` implies new residuals, a ``take.json`` implies its outputs;
- anything else is one of the documented leftovers of an interrupted write:
  ``.NAME.HOST-PID.XXXXXXXX.tmp`` and ``.STEM.HOST-PID.XXXXXXXX.tmpSUFFIX`` files
  (:mod:`trophies_graph.storage`), ``.NAME.tmp-HOST-PID.XXXXXXXX/`` and
  ``.NAME.old-HOST-PID.XXXXXXXX/`` folders (:mod:`trophies_graph.folder_store`), and for a batch
  the ``.attempts/`` markers and ``log.txt`` (a log written as the take runs, vouched for by no
  record);
- where the kill changed anything (and always after the last kill), the command run again in
  that folder succeeds, leaves no leftover and writes the new outputs. For ``batch`` the re-run
  finishes every take, skips exactly those whose ``take.json`` vouches for them and gives
  estimates equal to the uninterrupted run's, array by array.

``KILL_MOMENTS`` (environment) is N per command: default 2 (1 for ``run`` and ``batch``, the slowest);
``make fuzz`` sets 20; 0 skips the commands' kills. Each command prints its tally (pytest ``-s``): kills, kills that landed
mid-write (a temp file or folder left), between writes (old and new outputs side by side),
before the first write, after the end, re-runs. The writers themselves are also killed
mid-write for certain (a loop of large writes killed while a temp file exists), and the next
write's removal of the stale temps is checked.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "trophies_graph" / "data" / "pose2sim_multiperson"
ENV = {**os.environ, "PYTHONWARNINGS": "ignore"}


def moments(default: int) -> int:
    """N of this command: ``KILL_MOMENTS`` or ``default``; 0 skips the command's kills."""
    n = int(os.environ.get("KILL_MOMENTS", default))
    if n <= 0:
        pytest.skip("KILL_MOMENTS=0")
    return n


# ------------------------------------------------------------------------------ processes
def argv(*args) -> list[str]:
    return [sys.executable, "-m", "trophies_graph.cli", *map(str, args)]


def run_cli(args, cwd) -> float:
    """Run to completion (exit 0 asserted); the wall time (s)."""
    t0 = time.monotonic()
    proc = subprocess.run(argv(*args), capture_output=True, text=True, timeout=600, cwd=cwd, env=ENV)
    assert proc.returncode == 0, f"{args}: exit {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return time.monotonic() - t0


def kill_moments(D: float, n: int, seed: int, order: list[str]) -> list[tuple]:
    """N moments to kill at: ⌊N/2⌋ timed, ``("time", s)`` spread over (0, D) (slot i of k at
    D·(i + ½)/k ± 0.4 of a slot); the others at a write, ``("write", output, s)``: ``s`` (0–10 ms)
    after the command is seen writing ``output`` (its hidden temp file or folder appears),
    cycling through the outputs in the order they are written. Timed moments alone land mostly
    in start-up and computation: a command writes its outputs in its last few milliseconds."""
    rng = np.random.default_rng(seed)
    k = n // 2
    out = [("time", float(np.clip(D * (i + 0.5 + rng.uniform(-0.4, 0.4)) / k, 0.01, D))) for i in range(k)]
    out += [("write", order[i % len(order)], float(rng.uniform(0.0, 0.01))) for i in range(n - k)]
    return out


def _writing(out: Path, rel: str) -> bool:
    """Whether a write of ``out/rel`` is under way: its hidden temp file or folder exists."""
    target = out / rel
    name, stem, suffix = target.name, target.stem, target.suffix
    try:
        names = os.listdir(target.parent)
    except OSError:
        return False
    return any((n.startswith(f".{name}.") and (TEMP_FILE.fullmatch(n) or TEMP_DIR.fullmatch(n))) or
               (n.startswith(f".{stem}.") and n.endswith(f".tmp{suffix}") and TEMP_FILE.fullmatch(n)) for n in names)


def kill_at(args, moment: tuple, cwd, out: Path) -> bool:
    """Start the command, SIGKILL its process group at ``moment`` (:func:`kill_moments`); True
    if it ended first. Returns once no process of the group is left (no orphan writes on)."""
    proc = subprocess.Popen(argv(*args), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=cwd, env=ENV,
                            start_new_session=True)
    if moment[0] == "time":
        try:
            proc.wait(timeout=moment[1])
        except subprocess.TimeoutExpired:
            pass
    else:
        while proc.poll() is None and not _writing(out, moment[1]):
            time.sleep(0.0005)
        if proc.poll() is None:
            time.sleep(moment[2])
    if proc.poll() is not None:
        assert proc.returncode == 0, f"{args}: exit {proc.returncode} before the kill"
        return True
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:  # members of the group still being torn down
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.02)
    else:
        raise AssertionError(f"{args}: processes of the killed group survive")
    return False


# ------------------------------------------------------------------------------ readers
#: JSON keys whose values are run timings, host or process facts (not the result)
VOLATILE = {"wall_s", "solve_s", "t_start", "t_end", "cpu_s", "peak_rss_mb", "written", "startup_s", "mtime_ns",
            "pid", "host", "total", "detect_ms", "decode_ms", "ms_per_frame", "ms_per_frame_per_camera",
            "ms_per_frame_per_camera_median"}


def _strip(x):
    if isinstance(x, dict):
        if "sha256" in x:  # a record's digest of an output: its bytes hold the run's timings
            return "<digest>"
        return {k: _strip(v) for k, v in x.items() if k not in VOLATILE}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def _json_text(text: str, base) -> str:
    """The JSON ``text`` without run timings, every folder of ``base`` (a path or several) as <OUT>."""
    for b in sorted(map(str, base if isinstance(base, (tuple, list)) else [base]), key=len, reverse=True):
        text = text.replace(b, "<OUT>")
    data = _strip(json.loads(text))
    if isinstance(data, dict) and "takes" in data and "totals" in data:  # batch_report.json: a re-run
        data.pop("totals")                                                 # skips what the first run did
        for e in data["takes"]:
            e.pop("status", None)
    return json.dumps(data, sort_keys=True)


def _npz_sig(path: Path, base: Path) -> str:
    from trophies_graph.storage import load_npz

    h = hashlib.sha256()
    for name, a in sorted(load_npz(path, "output").items()):
        if name in VOLATILE:
            continue
        if name in ("meta", "meta_json"):
            text = bytes(a).decode() if a.dtype == np.uint8 else str(a)
            h.update(f"{name}:{_json_text(text, base)}".encode())
        else:
            h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def signature(path: Path, base: Path) -> str:
    """Read ``path`` with its real reader (raising if it is partial or corrupt) and return a
    digest of its content: the same for two complete writes of the same result."""
    name = path.name
    if path.is_dir():  # a session folder
        from trophies_graph.session import Session

        Session.load(path)
        return json.dumps({p.name: _sha(p) for p in sorted(path.iterdir())})
    if name == "estimate.npz":
        from trophies_graph.estimate import Estimate

        Estimate.load(path)
        return _npz_sig(path, base)
    if name.endswith(".npz"):
        if name.endswith("_smpl.npz"):
            with np.load(path, allow_pickle=False) as z:
                assert {"global_orient", "body_pose", "betas", "transl"} <= set(z.files)
        return _npz_sig(path, base)
    if name.endswith(".json"):
        return _json_text(path.read_text(), base)
    if name.endswith(".trc"):
        from trophies_graph.io.trc import read_trc

        assert np.isfinite(read_trc(path).points).any()
    elif name.endswith(".bvh"):
        import pybvh

        assert pybvh.read_bvh_file(str(path), world_up="+y").frame_count > 0
    elif name.endswith(".glb"):
        import pygltflib

        g = pygltflib.GLTF2().load(str(path))
        assert g.animations and len(g.binary_blob()) == g.buffers[0].byteLength
    elif name.endswith(".c3d"):
        import ezc3d

        assert ezc3d.c3d(str(path))["data"]["points"].shape[2] > 0
    elif name.endswith(".png"):
        from PIL import Image

        with Image.open(path) as im:
            im.load()
            return hashlib.sha256(im.tobytes()).hexdigest()
    else:
        raise AssertionError(f"{path}: no reader for this output")
    return _sha(path)


def signatures(out: Path, layout: list[str], base: Path) -> dict[str, str | None]:
    return {rel: signature(out / rel, base) if (out / rel).exists() else None for rel in layout}


# ------------------------------------------------------------------------------ leftovers
TEMP_FILE = re.compile(r"\..+\.[A-Za-z0-9_-]+-\d+\.[A-Za-z0-9_]+\.tmp(\.[A-Za-z0-9]+)?")
TEMP_DIR = re.compile(r"\..+\.(tmp|old)-[A-Za-z0-9_-]+-\d+\.[A-Za-z0-9_]+")


def leftovers(out: Path, layout: list[str], batch: bool = False) -> list[str]:
    """Paths under ``out`` that are not outputs, asserting each is a documented leftover."""
    outputs = set(layout)
    found = []
    for dirpath, dirnames, filenames in os.walk(out):
        d = Path(dirpath)
        rel_d = d.relative_to(out).as_posix()
        if rel_d in outputs:  # a session folder: read as a whole
            dirnames[:] = []
            continue
        for n in list(dirnames):
            rel = (d / n).relative_to(out).as_posix()
            if rel in outputs:
                continue
            if TEMP_DIR.fullmatch(n) or (batch and n == ".attempts"):
                found.append(rel + "/")
                dirnames.remove(n)  # anything may be inside a folder on its way in or out
            elif not any(o.startswith(rel + "/") for o in outputs):
                raise AssertionError(f"{rel}/: an unexpected folder after the kill")
        for n in filenames:
            rel = (d / n).relative_to(out).as_posix()
            if rel in outputs or (batch and n == "log.txt"):
                continue
            assert TEMP_FILE.fullmatch(n), f"{rel}: not an output and not a hidden temp file"
            found.append(rel)
    return found


def check_order(state: dict[str, str], order: list[str]) -> None:
    """``state`` {output: "new" | "old" | "both" | "absent"}: new up to some point, then not."""
    seen_not_new = None
    for rel in order:
        s = state[rel]
        if s == "new" and seen_not_new is not None:
            raise AssertionError(f"{rel} is new but {seen_not_new}, written before it, is {state[seen_not_new]}")
        if s in ("old", "absent"):
            seen_not_new = seen_not_new or rel


class Tally:
    def __init__(self, name: str):
        self.name = name
        self.counts = {"kills": 0, "mid_write": 0, "between_writes": 0, "before_first_write": 0, "after_end": 0,
                       "reruns": 0}

    def add(self, state: dict[str, str], left: list[str], ended: bool) -> None:
        self.counts["kills"] += 1
        kinds = set(state.values())
        if ended:
            self.counts["after_end"] += 1
        elif any(".attempts" not in x for x in left):
            self.counts["mid_write"] += 1
        elif "new" in kinds and kinds - {"new", "both"}:
            self.counts["between_writes"] += 1
        elif "new" not in kinds:
            self.counts["before_first_write"] += 1
        else:
            self.counts["after_end"] += 1  # every output written, killed while exiting

    def report(self) -> str:
        line = f"interrupted writes, {self.name}: " + ", ".join(f"{k} {v}" for k, v in self.counts.items())
        print(line)
        return line


def classify(sig, old, new, rel: str, absent_ok: bool) -> str:
    if sig is None:
        assert absent_ok, f"{rel}: missing after the kill (the previous complete file is lost)"
        return "absent"
    if sig == new and sig == old:
        return "both"
    if sig == new:
        return "new"
    if sig == old:
        return "old"
    raise AssertionError(f"{rel}: readable, but neither the previous nor the new complete file")


# ------------------------------------------------------------------------------ scenario
def kill_scenario(name, args_of, old_dir: Path, layout: list[str], order: list[str], n: int, seed: int, work: Path,
                  absent_ok=frozenset(), batch: bool = False, after_rerun=None):
    """Run ``args_of(folder)`` uninterrupted into a copy of ``old_dir`` (the reference: D, the
    write window, the new outputs), then kill it N times into fresh copies of ``old_dir``;
    checks in the module docstring."""
    old = signatures(old_dir, layout, old_dir)
    ref_dir = work / f"{name}-reference"
    shutil.copytree(old_dir, ref_dir, symlinks=True)
    D = run_cli(args_of(ref_dir), work)
    new = signatures(ref_dir, layout, (ref_dir, old_dir))
    assert all(v is not None for v in new.values()), new
    assert leftovers(ref_dir, layout, batch) == []
    tally = Tally(name)
    ds = kill_moments(D, n, seed, order)
    for i, moment in enumerate(ds):
        out = work / f"{name}-kill{i}"
        shutil.copytree(old_dir, out, symlinks=True)
        ended = kill_at(args_of(out), moment, work, out)
        sigs = signatures(out, layout, (out, old_dir))
        state = {rel: classify(sigs[rel], old[rel], new[rel], rel, rel in absent_ok or old[rel] is None)
                 for rel in layout}
        check_order(state, order)
        left = leftovers(out, layout, batch)
        if ended:
            assert all(s in ("new", "both") for s in state.values()), state
        tally.add(state, left, ended)
        changed = bool(left) or any(s not in ("old", "both") for s in state.values())
        if changed or i == len(ds) - 1:
            run_cli(args_of(out), work)
            tally.counts["reruns"] += 1
            assert signatures(out, layout, (out, old_dir)) == new, f"{name}: the re-run after the kill at {moment} differs"
            assert leftovers(out, layout, batch) == [], f"{name}: leftovers survive the re-run"
            if after_rerun is not None:
                after_rerun(out, state, ref_dir)
        shutil.rmtree(out)
    tally.report()
    return tally, ref_dir


# ------------------------------------------------------------------------------ data
@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("killed")


def _synth(folder: Path, seed: int, frames: int = 30) -> Path:
    from trophies_graph import synth

    synth.generate("static4", seed=seed, frames=frames).save(folder)
    return folder


def _main(*args) -> None:
    from trophies_graph.cli import main

    assert main([str(a) for a in args]) == 0, args


@pytest.fixture(scope="module")
def takes(work):
    """Two synthetic takes (seed 0 new, seed 1 old) and their solve outputs."""
    new = _synth(work / "take_new", 0)
    old = _synth(work / "take_old", 1)
    return new, old


# ------------------------------------------------------------------------------ commands
def test_solve_killed_at_random_moments(work, takes):
    new, old = takes
    prev = work / "solve_old"
    _main("solve", old / "session", "--out", prev, "--export", "trc", "smpl")
    args = lambda out: ["solve", new / "session", "--out", out, "--export", "trc", "smpl", "--overwrite"]  # noqa: E731
    layout = ["residuals.json", "estimate.npz", "person0.trc", "person0_smpl.npz"]
    kill_scenario("solve", args, prev, layout, layout, moments(2), 1, work)


def test_export_killed_at_random_moments(work, takes):
    new, old = takes
    prev = work / "export_old"
    formats = ["trc", "bvh", "gltf", "smpl", "c3d"]
    _main("export", old / "truth.npz", "--session", old / "session", "--format", *formats, "--out", prev)
    args = lambda out: ["export", new / "truth.npz", "--session", new / "session", "--format", *formats,  # noqa: E731
                        "--out", out, "--overwrite"]
    layout = ["person0.trc", "person0.bvh", "person0.glb", "person0_smpl.npz", "person0.c3d"]
    kill_scenario("export", args, prev, layout, layout, moments(2), 2, work)


def test_run_killed_at_random_moments(work):
    videos = [DEMO / f"cam0{i}.mp4" for i in range(1, 5)]
    common = [*videos, "--calibration", DEMO / "Calib.qca.txt", "--no-progress"]
    prev = work / "run_old"
    _main("run", *common, "--frames", "0:3", "--out", prev)
    args = lambda out: ["run", *common, "--frames", "0:4", "--out", out]  # noqa: E731
    layout = ["detections.npz", "session", "estimate.npz", "report.png", "report.json"]
    kill_scenario("run", args, prev, layout, layout, moments(1), 3, work)


def test_batch_killed_at_random_moments(work):
    """After each kill the re-run finishes every take, skips the takes whose record vouches for
    them, and its estimates equal the uninterrupted run's, array by array."""
    from trophies_graph.estimate import Estimate

    n_takes, frames = 3, 8
    prev = work / "batch_old"
    for k in range(n_takes):
        _synth(prev / f"take{k}", 10 + k, frames)
    _main("batch", prev, "--jobs", "1", "--no-progress")
    for k in range(n_takes):  # new inputs in place of the old ones, the old outputs kept
        for p in ("session", "truth.npz", "extras.npz"):
            q = prev / f"take{k}" / p
            shutil.rmtree(q) if q.is_dir() else q.unlink(missing_ok=True)
        _synth(work / "batch_new_inputs" / f"take{k}", k, frames)
        for p in (work / "batch_new_inputs" / f"take{k}").iterdir():
            shutil.move(str(p), prev / f"take{k}" / p.name)
    args = lambda root: ["batch", root, "--jobs", "1", "--no-progress"]  # noqa: E731
    per_take = ["residuals.json", "estimate.npz", "metrics.json", "take.json"]
    order = [f"take{k}/solve/{f}" for k in range(n_takes) for f in per_take] + ["batch_report.json"]
    layout = order + [f"take{k}/{p}" for k in range(n_takes) for p in ("session", "truth.npz", "extras.npz")]  # inputs
    records = {f"take{k}/solve/take.json" for k in range(n_takes)}

    def after_rerun(root: Path, state: dict, ref: Path) -> None:
        report = json.loads((root / "batch_report.json").read_text())
        status = {e["path"]: e["status"] for e in report["takes"]}
        want = {f"take{k}": "skipped" if state[f"take{k}/solve/take.json"] in ("new", "both") else "ok"
                for k in range(n_takes)}
        assert status == want, (status, want, state)
        for k in range(n_takes):
            a = Estimate.load(root / f"take{k}" / "solve" / "estimate.npz")
            b = Estimate.load(ref / f"take{k}" / "solve" / "estimate.npz")
            np.testing.assert_array_equal(a.w_T_c, b.w_T_c)
            for pa, pb in zip(a.people, b.people, strict=True):
                for f in ("w_T_root", "theta", "betas", "joints", "present"):
                    np.testing.assert_array_equal(getattr(pa, f), getattr(pb, f))

    kill_scenario("batch", args, prev, layout, order, moments(1), 4, work, absent_ok=records, batch=True,
                  after_rerun=after_rerun)


# ------------------------------------------------------------------------------ the writers, killed mid-write
WRITER = textwrap.dedent("""
    import sys, numpy as np
    from pathlib import Path
    from trophies_graph import storage
    kind, target = sys.argv[1], Path(sys.argv[2])
    big = np.arange(2_000_000, dtype=np.float64)
    text = "x" * 8_000_000
    print("ready", flush=True)
    i = 0
    while True:
        i += 1
        if kind == "npz":
            storage.save_npz(target, {"a": big + i, "i": np.array(i)})
        elif kind == "text":
            storage.write_text(target, f"{i}\\n" + text + f"\\n{i}\\n")
        elif kind == "atomic":
            with storage.atomic_path(target) as tmp:
                with open(tmp, "wb") as f:
                    for _ in range(8):
                        f.write(np.full(1_000_000, i, np.int64).tobytes())
        else:
            from tests.test_session import full_session
            full_session().save(target)
""")


def _check_complete(kind: str, target: Path) -> None:
    from trophies_graph.session import Session
    from trophies_graph.storage import load_npz

    if kind == "npz":
        d = load_npz(target)
        np.testing.assert_array_equal(d["a"], np.arange(2_000_000, dtype=np.float64) + int(d["i"]))
    elif kind == "text":
        lines = target.read_text().split("\n")
        assert len(lines) == 4 and lines[0] == lines[2] and len(lines[1]) == 8_000_000
    elif kind == "atomic":
        a = np.frombuffer(target.read_bytes(), np.int64)
        assert a.size == 8_000_000 and (a == a[0]).all()
    else:
        Session.load(target)


@pytest.mark.parametrize("kind,name", [("npz", "a.npz"), ("text", "a.txt"), ("atomic", "a.bin"),
                                       ("session", "session")])
def test_writers_killed_mid_write_leave_the_old_file_and_clean_up_after(tmp_path, kind, name):
    """A loop of large writes killed at random: the target is always a complete earlier write,
    the kill leaves hidden temp files only, and the next write removes them."""
    from trophies_graph import storage

    target = tmp_path / name
    rng = np.random.default_rng(5)
    mid_write = 0
    for _ in range(max(2, int(os.environ.get("KILL_MOMENTS", 2)))):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, kind, str(target)], cwd=ROOT, env=ENV,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
        assert proc.stdout.readline().strip() == b"ready", proc.stderr.read().decode()[-2000:]
        deadline = time.monotonic() + 60
        while not target.exists() and time.monotonic() < deadline:  # at least one complete write
            time.sleep(0.01)
        time.sleep(float(rng.uniform(0.0, 0.3)))
        while time.monotonic() < deadline and not any(p != target for p in tmp_path.iterdir()):
            time.sleep(0.0005)  # until a write is under way: the kill lands mid-write (or just after)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        proc.stderr.close()
        _check_complete(kind, target)
        left = [p for p in tmp_path.iterdir() if p != target]
        for p in left:
            assert (TEMP_DIR if p.is_dir() else TEMP_FILE).fullmatch(p.name), p
        mid_write += bool(left)
    assert mid_write > 0, "no kill landed mid-write: the writes are too short for this test"
    before = sorted(tmp_path.iterdir())
    subprocess.run([sys.executable, "-c", WRITER.replace("while True", "for _ in range(1)"), kind, str(target)],
                   cwd=ROOT, env=ENV, check=True, capture_output=True, timeout=120)
    _check_complete(kind, target)
    assert sorted(tmp_path.iterdir()) == [target], (before, sorted(tmp_path.iterdir()))
    assert storage.remove_stale_temps(target) == []


def test_stale_temps_of_live_or_other_writers_are_kept(tmp_path):
    """Only the temps of a writer that is gone are removed: this process's, a live process's and
    another host's recent ones stay; another host's older than STALE_AFTER_S go."""
    from trophies_graph import storage

    target = tmp_path / "e.npz"
    host = re.sub(r"[^A-Za-z0-9_-]", "_", __import__("socket").gethostname())
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    names = {
        "mine": f".e.npz.{host}-{os.getpid()}.abc123.tmp",
        "live": f".e.npz.{host}-{os.getppid()}.abc123.tmp",
        "dead": f".e.npz.{host}-{dead}.abc123.tmp",
        "elsewhere": f".e.npz.otherhost-{dead}.abc123.tmp",
        "elsewhere_old": f".e.npz.otherhost-{dead}.def456.tmp",
        "other_file": f".f.npz.{host}-{dead}.abc123.tmp",
    }
    for n in names.values():
        (tmp_path / n).write_bytes(b"partial")
    t_old = time.time() - storage.STALE_AFTER_S - 60
    os.utime(tmp_path / names["elsewhere_old"], (t_old, t_old))
    storage.save_npz(target, {"x": np.arange(3)})
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {"e.npz", names["mine"], names["live"], names["elsewhere"], names["other_file"]}


def test_atomic_files_get_the_permissions_open_would_give(tmp_path):
    """Temp files are made 0600 by mkstemp; the renamed file has the umask's mode (a new file)
    or the replaced file's mode, and a session folder the umask's folder mode."""
    from trophies_graph import storage

    mask = os.umask(0o022)
    try:
        a = storage.save_npz(tmp_path / "a.npz", {"x": np.arange(3)})
        t = storage.write_json(tmp_path / "t.json", {"x": 1})
        with storage.atomic_path(tmp_path / "c.bin") as tmp:
            tmp.write_bytes(b"data")
        for p in (a, t, tmp_path / "c.bin"):
            assert p.stat().st_mode & 0o777 == 0o644, (p, oct(p.stat().st_mode))
        os.chmod(a, 0o640)
        storage.save_npz(a, {"x": np.arange(4)})
        assert a.stat().st_mode & 0o777 == 0o640
        _synth(tmp_path / "take", 0, 3)
        s = tmp_path / "take" / "session"
        assert s.stat().st_mode & 0o777 == 0o755
        assert all(p.stat().st_mode & 0o777 == 0o644 for p in s.iterdir())
    finally:
        os.umask(mask)
