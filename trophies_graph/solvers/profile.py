"""Where a solve's time goes: factor families of a graph and their linearisation / error cost.

A factor's family is read from its type and the letters of its keys (:mod:`trophies_graph.keys`),
so any graph the builder makes can be profiled (and a NaN traced to its family) without a side
table. Families: ``keypoints`` (one block per person and frame), ``head tie``, ``trajectory``
(SLAM relative poses), ``camera source`` (Sim(3) pose factors), ``scene projection``, ``scene
depth``, ``floor contact``, ``stationary contact``, ``root smoothing``, ``theta smoothing``,
``joint limits``, ``floor normal``, ``gravity``, ``priors`` and ``other``.
"""

from __future__ import annotations

import time
from collections import defaultdict

import gtsam

from trophies_graph import keys as K


def _letters(factor) -> list[str]:
    return [chr(gtsam.Symbol(k).chr()) for k in factor.keys()]


def factor_family(factor) -> str:
    """The family name of one factor of a trophies_graph problem (module docstring)."""
    name = type(factor).__name__
    if name.startswith("Prior"):
        return "priors"
    if name.startswith("GenericProjectionFactor"):
        return "scene projection"
    if name.startswith("AttitudeFactor"):
        return "gravity"
    if name == "LinearContainerFactor":
        return "theta smoothing" if _letters(factor)[:1] == ["q"] else "linear"
    if name.startswith("BetweenFactor"):
        return "between"
    letters = _letters(factor)
    head = "".join(letters[:3])
    if head == "xqb" and "c" in letters and "e" in letters:
        return "head tie"
    if head == "xqb" and "c" in letters:
        return "keypoints"
    if head == "xqb" and "g" in letters:
        return "floor contact"
    if letters[:5] == ["x", "q", "x", "q", "b"]:
        return "stationary contact"
    if head == "xxx":
        return "root smoothing"
    if letters == ["q"]:
        return "joint limits"
    if letters == ["g"]:
        return "floor normal"
    if letters == ["s", "c", "c"]:
        return "trajectory"
    if letters == ["s", "c"]:
        return "camera source"
    if letters == ["c", "a", "p"]:
        return "scene depth"
    return "other"


def describe_factor(factor) -> str:
    """Family and keys of a factor, e.g. ``keypoints (x(0,12) q(0,12) …)``: for messages."""
    parts = []
    for k in factor.keys():
        try:
            kind, owner, frame = K.describe(k)
            parts.append(f"{kind} {owner}/{frame}")
        except Exception:  # noqa: BLE001 - a foreign key: gtsam's own format
            parts.append(gtsam.DefaultKeyFormatter(k))
    return f"{factor_family(factor)} [{', '.join(parts)}]"


def split_by_family(graph: gtsam.NonlinearFactorGraph) -> dict[str, gtsam.NonlinearFactorGraph]:
    """The factors of ``graph`` grouped into one graph per family (same factor objects, in order)."""
    out: dict[str, gtsam.NonlinearFactorGraph] = defaultdict(gtsam.NonlinearFactorGraph)
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        out[factor_family(f)].add(f)
    return dict(out)


def family_costs(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, other: gtsam.Values | None = None) -> dict:
    """Per family: number of factors, rows, seconds of ``linearize`` and of ``error``.

    ``error`` is timed at ``other`` (a different point, e.g. a trial step) then ``linearize`` at
    ``values``, as an LM iteration calls them, so caches keyed on the values (the batched body
    projector) do not hide work."""
    other = other if other is not None else values
    out = {}
    for fam, g in sorted(split_by_family(graph).items()):
        t0 = time.perf_counter()
        g.error(other)
        t1 = time.perf_counter()
        g.linearize(values)
        t2 = time.perf_counter()
        rows = sum(g.at(i).dim() for i in range(g.size()))
        out[fam] = {"factors": g.size(), "rows": int(rows), "error_s": t1 - t0, "linearize_s": t2 - t1}
    return out


def first_nonfinite_factor(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values):
    """(index, factor) of the first factor whose error at ``values`` is not finite, or None."""
    import math

    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        try:
            e = f.error(values)
        except Exception:  # noqa: BLE001 - a factor that cannot evaluate is the culprit too
            return i, f
        if not math.isfinite(e):
            return i, f
    return None


def elimination_cost(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ordering: gtsam.Ordering) -> dict:
    """Dense-block cost of eliminating ``graph`` along ``ordering`` (symbolic, no numbers):
    eliminating variable v of dimension d with separator dimension s (the variables it is tied to
    when its turn comes) costs d³/3 + d²·s + d·s² flops and ties its separator together.
    Returns {"gflop", "max_separator"}: a load-independent measure to compare orderings."""
    zero = values.zeroVectors()
    dims = {k: zero.at(k).size for k in values.keys()}
    adj: dict[int, set] = defaultdict(set)
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        ks = list(f.keys())
        for a in ks:
            adj[a].update(b for b in ks if b != a)
    gone, flops, worst = set(), 0.0, 0
    for i in range(ordering.size()):
        v = ordering.at(i)
        nb = adj[v] - gone
        s, d = sum(dims[u] for u in nb), dims[v]
        flops += d ** 3 / 3.0 + d * d * s + d * s * s
        worst = max(worst, s)
        for u in nb:
            adj[u] |= nb - {u}
        gone.add(v)
    return {"gflop": flops / 1e9, "max_separator": int(worst)}
