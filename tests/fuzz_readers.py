"""Fuzzing the readers: corrupted sessions, estimates, calibrations and checkpoints.

Run as ``python -m tests.fuzz_readers READER EXAMPLES`` (one process per reader, so a crash of the
reader — a segfault in gtsam — shows as this process's exit code). Hypothesis draws corruptions of
a valid file — byte flips, truncation, garbage appended, arrays re-packed with the wrong dtype or
shape, NaN / inf, empty or transposed arrays, ``.npy`` headers declaring huge shapes (with a
valid CRC), manifest entries deleted, retyped or made huge — and checks that reading either
succeeds with valid content or raises the library's own error (``TrophiesGraphError``), within a
second, without the process's peak memory growing by 500 MB. The summary is printed as JSON.
"""

from __future__ import annotations

import io
import json
import random
import resource
import shutil
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trophies_graph.errors import TrophiesGraphError

DATA = Path(__file__).parent / "data" / "pose2sim_demo" / "calibration"
#: a read's CPU seconds (process time: a loaded machine's waits do not count; a read that blocks
#: is caught by the test's subprocess timeout)
MAX_SECONDS = 1.0
MAX_GROWTH_MB = 500.0


# ---------------------------------------------------------------------- valid files to corrupt
def _session_folder(root: Path) -> Path:
    from trophies_graph import synth

    scene = synth.generate("static4", seed=0, frames=6)
    return scene.session.save(root / "session")


def _estimate_file(root: Path) -> Path:
    from trophies_graph import synth

    scene = synth.generate("static4", seed=0, frames=6)
    return scene.truth.save(root / "estimate.npz")


def _checkpoint_file(root: Path):
    from trophies_graph import synth
    from trophies_graph.solvers.online import OnlineConfig, OnlineEstimator

    scene = synth.generate("static4", seed=0, frames=9)
    est = OnlineEstimator.from_session(scene.session, config=OnlineConfig(warmup=4, entry_frames=3, window=None,
                                                                           warmup_iterations=3))
    for _ in est.stream(scene.session):
        pass
    path = root / "checkpoint.npz"
    est.save_checkpoint(path)
    return path, scene.session.cameras


# ---------------------------------------------------------------------- corruptions
def _npz_entries(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist()}


def _pack(entries: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for name, raw in entries.items():
            zf.writestr(name, raw)
    return buf.getvalue()


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, a, allow_pickle=False)
    return buf.getvalue()


def _huge_header(a: np.ndarray) -> bytes:
    """An .npy whose header declares a shape of ~10¹² elements over the original data."""
    raw = _npy(a)
    head_len = raw.index(b"\n") + 1
    header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000, 1000000), }"
    header = header + " " * (head_len - 10 - len(header) - 1) + "\n"
    return raw[:8] + len(header).to_bytes(2, "little") + header.encode("latin1") + raw[head_len:]


def _mutate_array(a: np.ndarray, kind: str, rng: random.Random) -> bytes:
    if kind == "huge_header":
        return _huge_header(np.zeros(a.shape) if a.dtype.kind not in "biuf" else np.asarray(a, dtype=np.float64))
    if kind == "dtype":
        if a.dtype.kind not in "biuf":
            return _npy(np.zeros(a.shape, rng.choice([np.int8, np.float32])))
        return _npy(a.astype(rng.choice([np.int8, np.float32, np.complex64, np.bool_, "U3"])))
    if kind == "shape":
        return _npy(a.reshape(-1)[: max(0, a.size - rng.randint(1, 3))] if a.size else np.zeros((2, 3)))
    if kind == "nan" and a.dtype.kind == "f" and a.size:
        b = a.copy()
        b.reshape(-1)[rng.randrange(a.size)] = rng.choice([np.nan, np.inf, -np.inf, 1e308])
        return _npy(b)
    if kind == "empty":
        return _npy(np.zeros((0,) + a.shape[1:], a.dtype))
    if kind == "transpose" and a.ndim >= 2:
        return _npy(np.ascontiguousarray(a.T))
    return _npy(a)


def _mutate_json(doc, rng: random.Random, depth: int = 0):
    """A copy of the JSON document with one entry deleted, retyped or made huge."""
    if isinstance(doc, dict) and doc:
        k = rng.choice(sorted(doc))
        out = dict(doc)
        if depth < 3 and isinstance(doc[k], (dict, list)) and rng.random() < 0.6:
            out[k] = _mutate_json(doc[k], rng, depth + 1)
        else:
            op = rng.randrange(4)
            if op == 0:
                del out[k]
            else:
                out[k] = [None, "x", 10 ** 12, -1, 1.5, [], {}, True][rng.randrange(8)]
        return out
    if isinstance(doc, list) and doc:
        i = rng.randrange(len(doc))
        out = list(doc)
        if isinstance(doc[i], (dict, list)) and depth < 3:
            out[i] = _mutate_json(doc[i], rng, depth + 1)
        else:
            out[i] = [None, "x", 10 ** 12, -1][rng.randrange(4)]
        return out
    return [None, "x", 10 ** 12, -1, {}][rng.randrange(5)]


def _corrupt_bytes(data: bytes, kind: str, rng: random.Random) -> bytes:
    if kind == "flip" and data:
        b = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        return bytes(b)
    if kind == "truncate":
        return data[:rng.randrange(len(data) + 1)]
    if kind == "append":
        return data + bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
    return data


def _corrupt_npz(data: bytes, kind: str, rng: random.Random, meta_key: str | None) -> bytes:
    if kind in ("flip", "truncate", "append"):
        return _corrupt_bytes(data, kind, rng)
    entries = _npz_entries(data)
    names = sorted(entries)
    if kind == "meta" and meta_key and f"{meta_key}.npy" in entries:
        arr = np.lib.format.read_array(io.BytesIO(entries[f"{meta_key}.npy"]))
        doc = _mutate_json(json.loads(bytes(arr).decode()), rng)
        entries[f"{meta_key}.npy"] = _npy(np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8))
        return _pack(entries)
    if kind == "drop":
        del entries[rng.choice(names)]
        return _pack(entries)
    name = rng.choice(names)
    arr = np.lib.format.read_array(io.BytesIO(entries[name]))
    entries[name] = _mutate_array(arr, kind, rng)
    return _pack(entries)


NPZ_KINDS = ["flip", "truncate", "append", "meta", "drop", "huge_header", "dtype", "shape", "nan", "empty",
             "transpose"]


# ---------------------------------------------------------------------- the readers
def _reader(name: str, root: Path):
    """(path of the file to corrupt, corrupt(data, kind, rng) -> data, read(path), kinds)."""
    if name == "estimate":
        from trophies_graph.estimate import Estimate

        path = _estimate_file(root)
        return path, lambda d, k, r: _corrupt_npz(d, k, r, "meta"), Estimate.load, NPZ_KINDS
    if name == "checkpoint":
        from trophies_graph.solvers.online import OnlineEstimator

        path, cameras = _checkpoint_file(root)
        return (path, lambda d, k, r: _corrupt_npz(d, k, r, "meta"),
                lambda p: OnlineEstimator.resume(p, cameras), NPZ_KINDS)
    if name == "toml":
        from trophies_graph.io import read_calibration

        path = root / "calib.toml"
        shutil.copy(DATA / "Calib_scene.toml", path)
        return path, _corrupt_text, read_calibration, TEXT_KINDS
    if name == "qca":
        from trophies_graph.io import read_calibration

        path = root / "calib.qca.txt"
        shutil.copy(DATA / "Calib.qca.txt", path)
        return path, _corrupt_text, read_calibration, TEXT_KINDS
    raise SystemExit(f"unknown reader {name!r}")


TEXT_KINDS = ["flip", "truncate", "append", "number", "delete_line", "duplicate_line"]


def _corrupt_text(data: bytes, kind: str, rng: random.Random) -> bytes:
    if kind in ("flip", "truncate", "append"):
        return _corrupt_bytes(data, kind, rng)
    lines = data.split(b"\n")
    i = rng.randrange(len(lines))
    if kind == "delete_line":
        del lines[i]
    elif kind == "duplicate_line":
        lines.insert(i, lines[i])
    else:  # a number replaced by an extreme or a non-number
        import re

        nums = list(re.finditer(rb"-?\d+(\.\d+)?(e-?\d+)?", data))
        if nums:
            m = rng.choice(nums)
            rep = rng.choice([b"nan", b"inf", b"1e400", b"-1", b"0", b"99999999999", b"x", b""])
            return data[:m.start()] + rep + data[m.end():]
    return b"\n".join(lines)


# ---------------------------------------------------------------------- session folders
def _session_reader(root: Path):
    from trophies_graph.session import Session

    folder = _session_folder(root)
    files = sorted(p.name for p in folder.iterdir())

    def corrupt_and_read(kind: str, rng: random.Random, work: Path):
        target = work / "s"
        if target.exists():
            shutil.rmtree(target)
        shutil.copytree(folder, target)
        fname = rng.choice(files)
        f = target / fname
        data = f.read_bytes()
        if fname == "manifest.json":
            if kind in ("flip", "truncate", "append"):
                data = _corrupt_bytes(data, kind, rng)
            else:
                data = json.dumps(_mutate_json(json.loads(data), rng)).encode()
        else:
            data = _corrupt_npz(data, kind, rng, None)
        f.write_bytes(data)
        return lambda: Session.load(target)

    return corrupt_and_read


def run(name: str, examples: int, seed: int = 0) -> dict:
    work = Path(tempfile.mkdtemp(prefix=f"fuzz-{name}-"))
    stats = {"reader": name, "examples": 0, "ok": 0, "refused": 0, "max_seconds": 0.0}
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    try:
        if name == "session":
            corrupt_and_read, kinds = _session_reader(work), NPZ_KINDS
            corrupt_and_read("none", random.Random(0), work)()  # warm: the first read compiles kernels
        else:
            path, corrupt, read, kinds = _reader(name, work)
            original = path.read_bytes()
            read(path)  # warm: the first read compiles kernels (not the corruption's cost)

            def corrupt_and_read(kind, rng, _work):
                path.write_bytes(corrupt(original, kind, rng))
                return lambda: read(path)

        @settings(max_examples=examples, derandomize=True, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(kind=st.sampled_from(kinds), salt=st.integers(0, 2 ** 32 - 1))
        def check(kind, salt):
            rng = random.Random(seed * 7919 + salt)
            read_it = corrupt_and_read(kind, rng, work)
            t0 = time.process_time()
            try:
                read_it()
                stats["ok"] += 1
            except TrophiesGraphError:
                stats["refused"] += 1
            dt = time.process_time() - t0
            stats["examples"] += 1
            stats["max_seconds"] = max(stats["max_seconds"], dt)
            assert dt < MAX_SECONDS, f"{name}: a {kind} corruption took {dt:.2f} CPU s to read"

        check()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    stats["rss_growth_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0 - rss0
    assert stats["rss_growth_mb"] < MAX_GROWTH_MB, stats
    return stats


if __name__ == "__main__":
    print(json.dumps(run(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) > 3 else 0)))
