"""``trophies-graph eval ESTIMATE GROUND_TRUTH``: score an estimate against ground truth."""

from __future__ import annotations

import argparse

from trophies_graph import evaluate


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("estimate", metavar="ESTIMATE")
    p.add_argument("ground_truth", metavar="GROUND_TRUTH")
    p.add_argument("--json", metavar="PATH")


def run(args) -> None:
    evaluate.main(args.estimate, args.ground_truth, json_path=args.json)
