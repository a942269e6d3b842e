"""Takes under a batch ROOT: what one is, where its outputs go, and the fingerprint that says
whether it is done.

A **session take** is a session folder (``manifest.json``). Its take folder is the session's
parent when the session folder is named ``session`` (the layout ``trophies-graph synth --out D``
writes: ``D/session``, ground truth ``D/truth.npz``), else the session folder itself. Outputs go
to ``TAKE/solve/`` (``estimate.npz``, ``residuals.json`` as ``trophies-graph solve`` writes them,
``metrics.json`` as ``trophies-graph eval --json`` when ``TAKE/truth.npz`` exists, ``take.json``
the record, ``log.txt``).

A **video take** is a folder with video files (in it or in its ``videos/``) and no session; its
calibration is a ``Calib*.toml`` / ``*.qca.txt`` in the folder, or the one file of a
``calibration/`` folder in it or in a folder above it up to ROOT (Pose2Sim's session-level
calibration). Outputs go to ``TAKE/run/``. A folder with both a session and videos is a session
take (the session is what the videos gave).

Discovery follows symbolic links (a loop is entered once), skips hidden folders (``.*``) and
never descends into a session folder or a take's output, ``videos/`` or ``calibration/`` folder.

The **fingerprint** of a take is the SHA-256 of its kind, the SHA-256 of every input file
(session files except ``Config.toml``, the truth, videos, calibration, a model file, the videos
of the exports) and its
effective configuration (``[solve]`` for a session take, ``[run]`` for a video take); a file whose size and modification time match the previous record
reuses the recorded digest instead of being read again.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from trophies_graph.errors import InputError
from trophies_graph.pipeline.config import CONFIG_NAME, path_options

SESSION_MANIFEST = "manifest.json"
TRUTH_NAME = "truth.npz"
OUTPUT_DIRS = {"session": "solve", "video": "run"}
RECORD_NAME = "take.json"
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
CALIBRATION_SUFFIXES = (".toml", ".qca.txt", ".qca")
#: version of the fingerprint recipe (a change re-runs everything)
FINGERPRINT_VERSION = 1


@dataclass(frozen=True)
class Take:
    """One take: ``folder`` (outputs under ``folder/solve`` or ``folder/run``), ``rel`` its path
    relative to ROOT (posix, ``.`` for ROOT itself), ``kind`` ``session`` or ``video``.
    ``problem``: why a video take cannot be run as found (no or several calibrations), else None."""

    folder: Path
    rel: str
    kind: str
    session: Path | None = None
    truth: Path | None = None
    videos: tuple[Path, ...] = ()
    calibration: Path | None = None
    problem: str | None = None
    candidates: tuple[Path, ...] = field(default=(), compare=False)

    @property
    def out_dir(self) -> Path:
        return self.folder / OUTPUT_DIRS[self.kind]

    def input_files(self) -> list[Path]:
        """The files whose content defines this take (configuration aside), sorted."""
        if self.kind == "session":
            files = [p for p in self.session.iterdir()
                     if p.is_file() and not p.name.startswith(".") and p.name != CONFIG_NAME]
            if self.truth is not None and self.truth.parent != self.session:
                files.append(self.truth)
        else:
            files = list(self.videos) + ([self.calibration] if self.calibration else [])
        return sorted(files)


def _is_video(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES and not p.name.startswith(".")


def _is_calibration(p: Path, anywhere: bool) -> bool:
    name = p.name.lower()
    if not p.is_file() or name.startswith(".") or p.name == CONFIG_NAME:
        return False
    if not name.endswith(CALIBRATION_SUFFIXES):
        return False
    return anywhere or name.startswith("calib")


def _videos(folder: Path) -> list[Path]:
    out = [p for p in folder.iterdir() if _is_video(p)]
    sub = folder / "videos"
    if sub.is_dir():
        out += [p for p in sub.iterdir() if _is_video(p)]
    return sorted(out)


def _calibration(folder: Path, root: Path) -> tuple[Path | None, str | None, tuple[Path, ...]]:
    """(the calibration file, a problem or None, the candidates) of a video take in ``folder``."""
    looked = []
    here = sorted(p for p in folder.iterdir() if _is_calibration(p, anywhere=False))
    looked.append(str(folder))
    if len(here) == 1:
        return here[0], None, tuple(here)
    if len(here) > 1:
        return None, f"several calibration files: {', '.join(p.name for p in here)}; keep one", tuple(here)
    d = folder
    while True:
        cal = d / "calibration"
        if cal.is_dir():
            found = sorted(p for p in cal.iterdir() if _is_calibration(p, anywhere=True))
            looked.append(str(cal))
            if len(found) == 1:
                return found[0], None, tuple(found)
            if len(found) > 1:
                return None, (f"several calibration files in {cal}: {', '.join(p.name for p in found)}; "
                              "keep one, or put the take's own Calib*.toml in its folder"), tuple(found)
        if d == root or d.parent == d:
            break
        d = d.parent
    return None, f"no calibration file (Calib*.toml, *.qca.txt) found in {', '.join(looked)}", ()


def _children(folder: Path) -> list[Path]:
    try:
        return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
    except OSError as exc:
        raise InputError(f"{folder}: cannot list ({exc})") from None


def _rel(path: Path, root: Path) -> str:
    rel = path.relative_to(root).as_posix()
    return rel or "."


def discover(root) -> list[Take]:
    """Every take under ``root`` in path order (see the module docstring)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: no such folder (the batch ROOT)")
    takes: list[Take] = []

    def visit(d: Path, ancestors: frozenset):
        real = os.path.realpath(d)
        if real in ancestors:  # a symlink loop: this folder is one of its own ancestors
            return
        ancestors = ancestors | {real}
        if (d / SESSION_MANIFEST).is_file():
            folder = d.parent if d.name == "session" and d != root else d
            truth = folder / TRUTH_NAME
            takes.append(Take(folder, _rel(folder, root), "session", session=d,
                              truth=truth if truth.is_file() else None))
            return
        skip: set[str] = set()
        if (d / "session" / SESSION_MANIFEST).is_file():
            skip |= set(OUTPUT_DIRS.values())
        else:
            videos = _videos(d)
            if videos:
                cal, problem, cands = _calibration(d, root)
                takes.append(Take(d, _rel(d, root), "video", videos=tuple(videos), calibration=cal,
                                  problem=problem, candidates=cands))
                skip |= {"videos", "calibration", *OUTPUT_DIRS.values()}
        for child in _children(d):
            if child.name not in skip:
                visit(child, ancestors)

    visit(root, frozenset())
    if not takes:
        raise InputError(f"{root}: no takes found (a take is a session folder with {SESSION_MANIFEST}, "
                         f"or a folder of videos {'/'.join(VIDEO_SUFFIXES)} with a calibration file)")
    return takes


def check_distinct_outputs(takes: list[Take]) -> None:
    """:class:`InputError` listing every group of takes that would write the same output folder
    (the same folder reached twice, e.g. through a symbolic link)."""
    by_out: dict[str, list[Take]] = {}
    for t in takes:
        by_out.setdefault(os.path.realpath(t.out_dir), []).append(t)
    clashes = [(out, ts) for out, ts in by_out.items() if len(ts) > 1]
    if clashes:
        lines = [f"takes {', '.join(repr(t.rel) for t in ts)} would all write {out}" for out, ts in clashes]
        raise InputError("two takes would write the same output (the same folder reached twice, e.g. "
                         "through a symbolic link; remove one path): " + "; ".join(lines))


# ====================================================================== fingerprints
def file_digest(path: Path, previous: dict | None = None) -> dict:
    """{"size", "mtime_ns", "sha256"} of ``path``; ``previous`` (an earlier result for the same
    file) is reused when size and modification time match."""
    try:
        st = path.stat()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    if previous and previous.get("size") == st.st_size and previous.get("mtime_ns") == st.st_mtime_ns \
            and previous.get("sha256"):
        return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": previous["sha256"]}
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": h.hexdigest()}


def relevant_config(take: Take, config: dict) -> dict:
    """The sections of the effective configuration that change this take's result."""
    names = ("solve",) if take.kind == "session" else ("run",)
    return {s: config[s] for s in names if s in config}


def fingerprint(take: Take, config: dict, previous_inputs: dict | None = None) -> tuple[str, dict]:
    """(fingerprint hex, {input name: digest}) of ``take`` with effective ``config``.

    Input names are relative to the take folder when inside it, else absolute; a model file
    named by the configuration is an input too."""
    previous_inputs = previous_inputs or {}
    files = take.input_files()
    relevant = relevant_config(take, config)
    for name, section in relevant.items():  # model files, videos for the exports: inputs too
        for key in path_options(name):
            for value in section.get(key) if isinstance(section.get(key), list) else [section.get(key)]:
                if isinstance(value, str) and Path(value).is_absolute():
                    files.append(Path(value))
    inputs = {}
    for p in files:
        try:
            name = p.relative_to(take.folder).as_posix()
        except ValueError:
            name = str(p)
        inputs[name] = file_digest(p, previous_inputs.get(name))
    blob = json.dumps({"version": FINGERPRINT_VERSION, "kind": take.kind,
                       "inputs": {k: v["sha256"] for k, v in inputs.items()},
                       "config": relevant}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest(), inputs


def read_record(take: Take) -> dict | None:
    """The take's record (``take.json`` of its output folder), or None if missing or unreadable."""
    p = take.out_dir / RECORD_NAME
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def record_vouches(take: Take, record: dict | None, fp: str) -> bool:
    """True when ``record`` was written for fingerprint ``fp`` and every output it lists is there
    with the recorded size and digest (a half-written or edited output re-runs the take)."""
    if not record or record.get("fingerprint") != fp or record.get("status") != "ok":
        return False
    outputs = record.get("outputs")
    if not isinstance(outputs, dict) or not outputs:
        return False
    for name, digest in outputs.items():
        p = take.out_dir / name
        if not p.is_file() or p.stat().st_size != digest.get("size"):
            return False
        if file_digest(p)["sha256"] != digest.get("sha256"):
            return False
    return True
