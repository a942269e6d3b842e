"""Fuzzed files never crash, hang or blow up the readers (tests/fuzz_readers.py).

Each reader runs in its own process, so a segfault shows as a failed exit code. ``make test``
runs ``FUZZ_EXAMPLES`` (default 200) corruptions per reader with a fixed seed; ``make fuzz`` runs
2,000 per reader.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "200"))


@pytest.mark.parametrize("reader", ["session", "estimate", "toml", "qca", "checkpoint"])
def test_fuzzed_files_are_read_or_refused(reader):
    proc = subprocess.run([sys.executable, "-m", "tests.fuzz_readers", reader, str(EXAMPLES)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60 + 3 * EXAMPLES)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    stats = json.loads(proc.stdout.strip().splitlines()[-1])
    print(stats)
    assert stats["examples"] >= EXAMPLES
    assert stats["max_seconds"] < 1.0 and stats["rss_growth_mb"] < 500.0
    assert stats["refused"] > 0  # the corruptions reach the checks
