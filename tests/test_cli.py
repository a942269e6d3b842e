"""The command line end to end on a small scene: synth → solve → eval, benchmarks, errors."""

from __future__ import annotations

import json

import pytest

from trophies_graph.cli import main


def test_synth_solve_eval_round_trip(tmp_path, capsys):
    scene = tmp_path / "scene"
    assert main(["synth", "--preset", "static4", "--seed", "2", "--frames", "30", "--out", str(scene),
                 "--png", str(tmp_path / "scene.png")]) == 0
    assert (scene / "session" / "manifest.json").is_file() and (tmp_path / "scene.png").stat().st_size > 10_000
    out = tmp_path / "solved"
    assert main(["solve", str(scene / "session"), "--out", str(out), "--camera-source", "rig"]) == 0
    assert main(["eval", str(out / "estimate.npz"), str(scene / "truth.npz"), "--json", str(tmp_path / "m.json")]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["w_mpjpe_se3_mm"] < 30.0 and m["rra_5"] == 1.0
    assert "w_mpjpe_se3_mm" in capsys.readouterr().out
    residuals = json.loads((out / "residuals.json").read_text())
    assert set(residuals["per_camera"]) == {"cam0", "cam1", "cam2", "cam3"}


def test_errors_are_reported_not_raised(tmp_path, capsys):
    assert main(["solve", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "error" in capsys.readouterr().err
    assert main(["synth", "--preset", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "invalid choice: 'nope'" in capsys.readouterr().err
    assert main(["bench", "no-such-bench"]) == 2


def test_bench_synth_quick_writes_json(tmp_path):
    path = tmp_path / "synth.json"
    assert main(["bench", "synth", "--quick", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    assert result["synth_static4_s"] > 0 and result["frames"] == 300


def test_bench_options_a_benchmark_lacks_are_named(capsys):
    assert main(["bench", "synth", "--quick", "--preset", "static4"]) == 2
    assert "bench synth: --preset is not an option" in capsys.readouterr().err
    assert main(["bench", "synth", "--quick", "--row", "full"]) == 2
    assert "--row is not an option" in capsys.readouterr().err
    assert main(["bench", "synth", "--quick", "--seeds", "2"]) == 2
    assert "--seeds is not an option" in capsys.readouterr().err


def test_bench_ablation_rejects_unknown_rows_and_presets():
    from trophies_graph.bench import ablation

    with pytest.raises(ValueError, match="unknown row"):
        ablation.run(rows=["fulll"])
    with pytest.raises(ValueError, match="unknown preset"):
        ablation.run(presets=["static5"])
