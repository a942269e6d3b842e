"""``trophies-graph synth --preset NAME --out DIR``: a synthetic session with ground truth."""

from __future__ import annotations

import argparse
from pathlib import Path

from trophies_graph import synth
from trophies_graph.argtypes import non_negative_int, positive_int
from trophies_graph.viz.plots import scene_figure


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", required=True, choices=list(synth.PRESETS))
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--frames", type=positive_int, default=None, help="override the preset's frame count")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--png", metavar="PATH", help="also draw the scene (cameras, people, floor)")
    p.add_argument("--model", default="builtin",
                   help="body model that generates the people: builtin, anny, or a SMPL/SMPL-X file")


def run(args) -> None:
    scene = synth.generate(args.preset, seed=args.seed, frames=args.frames, model=args.model)
    out = Path(args.out)
    scene.save(out)
    print(f"wrote {args.preset} (seed {args.seed}, {scene.session.n_frames} frames, "
          f"{scene.session.n_cameras} cameras, {scene.session.n_people} people of body model "
          f"{scene.truth.people[0].model}) to {out}")
    if args.png:
        print(f"wrote {scene_figure(scene, args.png)}")
