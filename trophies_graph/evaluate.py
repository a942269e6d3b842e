"""Score an :class:`~trophies_graph.estimate.Estimate` against ground truth (another Estimate).

Conventions (array-level definitions in :mod:`trophies_graph.metrics`):

- People are matched by ``person_id`` (or by ``person_map``: estimate id → truth id). A person is
  evaluated on the frames where it is ``present`` in both. Joints are ``PersonTrack.joints``
  (T, J, 3); both skeletons must have the same J.
- Cameras are matched by name. The **world alignment** A is the HSfM SE(3) of
  :func:`~trophies_graph.metrics.align_cameras` over all matched camera-frames (Umeyama on
  centres, pose fallback when degenerate); with no matched camera, the SE(3) Umeyama of all
  evaluated joints of all matched people. A is used by ``w_mpjpe_se3_mm``, ``accel_mm``, the
  physics metrics and the gravity / floor-normal errors.
- Body metrics of the flat dict pool every evaluated joint sample of every person (the mean over
  all samples, not the mean of per-person means); ``people`` holds the per-person values.
- Penetration and skating use the ground-truth contact ``truth.people[h].contact`` (T, J) on the
  predicted joints moved by A; penetration is measured against the **true** floor
  (``truth.floor``), skating horizontally w.r.t. the true floor normal (or −truth.gravity when
  there is no floor). Without truth contact (or, for penetration, without a true floor) they are
  NaN.
- Scale error: Sim(3) of predicted to true camera centres (``align_cameras(with_scale=True)``);
  if the true or predicted centres are all at one place (one static camera) or there are no
  cameras, the Sim(3) Umeyama of all evaluated joints instead (``meta.scale_source``).
- A metric that cannot be computed is NaN in the dict and ``null`` in the JSON file.
"""

from __future__ import annotations

import math

import numpy as np

from trophies_graph import metrics as M
from trophies_graph.errors import InputError
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.storage import write_json

__all__ = ["evaluate", "format_table", "main", "METRIC_INFO", "PERSON_METRICS"]

#: key → (unit, convention) for every metric of the flat dict, in table order.
METRIC_INFO: dict[str, tuple[str, str]] = {
    "w_mpjpe_mm": ("mm", "WHAM/TRAM: chunks of 100 frames, Sim(3) on the first 2 frames"),
    "wa_mpjpe_mm": ("mm", "WHAM/TRAM: chunks of 100 frames, Sim(3) on the whole chunk"),
    "w_mpjpe_se3_mm": ("mm", "HSfM: SE(3) of the cameras, no scale"),
    "pa_mpjpe_mm": ("mm", "per frame and person Sim(3) Procrustes"),
    "accel_mm": ("mm/frame²", "‖Δ²pred − Δ²gt‖ after the camera SE(3)"),
    "te_m": ("m", "camera centres after SE(3) (Umeyama)"),
    "s_te_m": ("m", "camera centres after Sim(3) (Umeyama)"),
    "rot_err_deg": ("deg", "camera rotations after the camera SE(3)"),
    "rra_5": ("frac", "camera pairs, relative rotation ≤ 5°, per frame"),
    "rra_10": ("frac", "camera pairs, relative rotation ≤ 10°, per frame"),
    "cca_10": ("frac", "centre error < 10% scene scale after SE(3)"),
    "s_cca_10": ("frac", "centre error < 10% scene scale after Sim(3)"),
    "penetration_p95_mm": ("mm", "GT-contact joints below the true floor, p95"),
    "penetration_mean_mm": ("mm", "GT-contact joints below the true floor, mean"),
    "foot_skate_mm": ("mm/frame", "horizontal motion in GT contact"),
    "gravity_err_deg": ("deg", "gravity after the camera SE(3)"),
    "floor_normal_err_deg": ("deg", "floor normal after the camera SE(3)"),
    "scale_err_pct": ("%", "|1/s−1|·100, s: Sim(3) pred→true of camera centres (joints without cameras)"),
}
#: metrics reported per person under ``people`` (besides ``n_frames`` and ``coverage``).
PERSON_METRICS = (
    "w_mpjpe_mm", "wa_mpjpe_mm", "w_mpjpe_se3_mm", "pa_mpjpe_mm", "accel_mm",
    "penetration_p95_mm", "penetration_mean_mm", "foot_skate_mm",
)
NAN = float("nan")


def _match_people(estimate: Estimate, truth: Estimate, person_map) -> list[tuple[PersonTrack, PersonTrack]]:
    if person_map is None:
        ids = [p.person_id for p in estimate.people]
        pairs = {i: i for i in ids if any(q.person_id == i for q in truth.people)}
    else:
        if not isinstance(person_map, dict):
            raise InputError(f"person_map: expected a dict estimate id → truth id, got {type(person_map).__name__}")
        targets = list(person_map.values())
        if len(set(targets)) != len(targets):
            raise InputError(f"person_map: two estimate people map to one truth person ({person_map})")
        pairs = dict(person_map)
    out = []
    for e_id, t_id in pairs.items():
        try:
            e = estimate.person(e_id)
        except InputError as exc:
            raise InputError(f"person_map: estimate {exc}") from None
        try:
            t = truth.person(t_id)
        except InputError as exc:
            raise InputError(f"person_map: truth {exc}") from None
        if e.joints.shape[1] != t.joints.shape[1]:
            raise InputError(
                f"person {e_id!r}: estimate joints have J={e.joints.shape[1]}, truth {t_id!r} "
                f"has J={t.joints.shape[1]}; metrics compare the same skeleton"
            )
        out.append((e, t))
    return out


def _pooled(arrays: list[np.ndarray]) -> float:
    if not arrays:
        return NAN
    return M._nanmean(np.concatenate([np.ravel(a) for a in arrays]))


def _penetration(depths: list[np.ndarray]) -> tuple[float, float]:
    d = np.concatenate([np.ravel(a) for a in depths]) if depths else np.zeros(0)
    d = d[np.isfinite(d)]
    if not d.size:
        return NAN, NAN
    return float(np.percentile(d, 95)), float(d.mean())


def _world_alignment(P: np.ndarray, G: np.ndarray, pe: np.ndarray, pg: np.ndarray, T: int):
    """Camera metrics and the world alignment → ``(A, scores, sources)``.

    ``P``, ``G`` (T, C, 4, 4) predicted / true ``w_T_c`` of the matched cameras; ``pe``, ``pg``
    (N, 3) m all evaluated joint samples. ``A``: the cameras' SE(3) (:func:`M.align_cameras`), else
    the joints' SE(3) Umeyama, else None; ``scores``: the camera metrics and ``scale_err_pct``
    (cameras when their centres spread, else joints); ``sources``: ``alignment`` and
    ``scale_source`` ("cameras", "people" or None)."""
    scores: dict = {}
    sources: dict = {"alignment": None, "scale_source": None}
    A = None
    if P.shape[1] and T:
        A = M.align_cameras(P, G)
        sources["alignment"] = "cameras"
        scores["te_m"] = M.translation_error(P, G)
        scores["s_te_m"] = M.translation_error(P, G, with_scale=True)
        scores["rot_err_deg"] = M.rotation_error_deg(P, G, alignment=A)
        scores["rra_5"] = M.rra(P, G, 5.0)
        scores["rra_10"] = M.rra(P, G, 10.0)
        scores["cca_10"] = M.cca(P, G, 10.0)
        scores["s_cca_10"] = M.cca(P, G, 10.0, with_scale=True)
        cp, cg = P[..., :3, 3].reshape(-1, 3), G[..., :3, 3].reshape(-1, 3)
        spread = min(np.ptp(cp, axis=0).max(), np.ptp(cg, axis=0).max())
        if spread > 1e-9:
            scores["scale_err_pct"] = M.scale_pct(M.align_cameras(P, G, with_scale=True).s)
            sources["scale_source"] = "cameras"
    elif len(pe):
        A = M.umeyama(pe, pg, with_scale=False)
        sources["alignment"] = "people"
    if sources["scale_source"] is None and len(pe):
        scores["scale_err_pct"] = M.scale_error_pct(pe, pg)
        sources["scale_source"] = "people"
    return A, scores, sources


def _person_samples(e: PersonTrack, t: PersonTrack, m: np.ndarray, A, floor, up: np.ndarray,
                    chunk: int) -> tuple[dict, np.ndarray, np.ndarray]:
    """One matched person on its evaluated frames ``m`` (T,) bool → ``(r, skate, pen)``: ``r``
    metric key → per-sample errors (mm; NaN arrays for the aligned metrics when ``A`` is None),
    ``skate`` (mm/frame) and ``pen`` (mm) samples of the predicted joints moved by ``A`` under the
    truth contact (empty without contact or alignment; ``pen`` also without the true ``floor``)."""
    pj, gj = e.joints, t.joints
    r = {
        "w_mpjpe_mm": M.w_mpjpe(pj, gj, m, chunk=chunk, reduce=False),
        "wa_mpjpe_mm": M.wa_mpjpe(pj, gj, m, chunk=chunk, reduce=False),
        "pa_mpjpe_mm": M.pa_mpjpe(pj, gj, m, reduce=False),
    }
    aligned = A.apply(pj) if A is not None else None
    r["w_mpjpe_se3_mm"] = M.mpjpe(aligned, gj, m, reduce=False) if A is not None else np.full(m.shape, NAN)
    r["accel_mm"] = M.accel_error(aligned, gj, m, reduce=False) if A is not None else np.full(m.shape, NAN)
    pen = np.zeros(0)
    skate = np.zeros(0)
    if t.contact is not None and A is not None:
        skate = M.foot_skating(aligned, t.contact, m, up=up, reduce=False)
        if floor is not None:
            pen = M.penetration_depths_mm(aligned, floor, t.contact & m[:, None])
    return r, skate, pen


def _people_metrics(pairs: list, masks: list, A, floor, up: np.ndarray, chunk: int) -> tuple[dict, dict]:
    """Matched people → ``(pools, people)``: pool name → per-person sample arrays (pooled by the
    caller), and truth person id → {:data:`PERSON_METRICS`, "n_frames", "coverage"}."""
    pools: dict[str, list] = {k: [] for k in ("w", "wa", "se3", "pa", "acc", "skate", "pen")}
    people = {}
    for (e, t), m in zip(pairs, masks):
        r, skate, pen = _person_samples(e, t, m, A, floor, up, chunk)
        for key, pool in (("w_mpjpe_mm", "w"), ("wa_mpjpe_mm", "wa"), ("w_mpjpe_se3_mm", "se3"),
                          ("pa_mpjpe_mm", "pa"), ("accel_mm", "acc")):
            pools[pool].append(r[key])
        pools["skate"].append(skate)
        pools["pen"].append(pen)
        p95, mean = _penetration([pen])
        n_truth = int(t.present.sum())
        people[t.person_id] = {
            **{k: M._nanmean(v) for k, v in r.items()},
            "penetration_p95_mm": p95, "penetration_mean_mm": mean,
            "foot_skate_mm": M._nanmean(skate),
            "n_frames": int(m.sum()), "coverage": (float(m.sum()) / n_truth) if n_truth else NAN,
        }
        people[t.person_id] = {k: people[t.person_id][k] for k in (*PERSON_METRICS, "n_frames", "coverage")}
    return pools, people


def evaluate(estimate: Estimate, truth: Estimate, person_map: dict[str, str] | None = None,
             chunk: int = 100) -> dict:
    """All metrics of ``estimate`` against ``truth`` as one flat dict (see the module docstring).

    Keys: those of :data:`METRIC_INFO` (floats, NaN when not computable), ``people``
    ({person_id: {metric: value, "n_frames", "coverage"}}, keyed by the truth id) and ``meta``
    (alignment and scale sources, counts, unmatched ids). ``person_map`` maps estimate person
    ids to truth ids and then lists every pair to evaluate. Both estimates must have the same
    number of frames (frame t of one is frame t of the other).
    """
    if not isinstance(estimate, Estimate) or not isinstance(truth, Estimate):
        raise InputError("evaluate: estimate and truth must be trophies_graph.estimate.Estimate objects")
    if estimate.n_frames != truth.n_frames:
        raise InputError(f"evaluate: estimate has {estimate.n_frames} frames, truth has {truth.n_frames}")
    pairs = _match_people(estimate, truth, person_map)
    T = truth.n_frames

    # ---------------------------------------------------------------- cameras and world alignment
    common = [n for n in truth.camera_names if n in estimate.camera_names]
    ie = [estimate.camera_names.index(n) for n in common]
    it = [truth.camera_names.index(n) for n in common]
    P, G = estimate.w_T_c[:, ie], truth.w_T_c[:, it]
    out: dict = {k: NAN for k in METRIC_INFO}
    meta = {
        "n_frames": T, "n_cameras": len(common), "n_people": len(pairs),
        "unmatched_truth_people": [p.person_id for p in truth.people if p.person_id not in {t.person_id for _, t in pairs}],
        "unmatched_estimate_people": [p.person_id for p in estimate.people if p.person_id not in {e.person_id for e, _ in pairs}],
        "unmatched_cameras": [n for n in truth.camera_names if n not in common],
        "alignment": None, "scale_source": None, "chunk_frames": int(chunk),
    }
    masks = [e.present & t.present for e, t in pairs]
    pe = np.concatenate([e.joints[m].reshape(-1, 3) for (e, _), m in zip(pairs, masks)]) if pairs else np.zeros((0, 3))
    pg = np.concatenate([t.joints[m].reshape(-1, 3) for (_, t), m in zip(pairs, masks)]) if pairs else np.zeros((0, 3))
    A, scores, sources = _world_alignment(P, G, pe, pg, T)
    out.update(scores)
    meta.update(sources)

    # ---------------------------------------------------------------- gravity and floor
    if A is not None:
        out["gravity_err_deg"] = M.direction_error_deg(estimate.gravity, truth.gravity, rotation=A.R)
        if estimate.floor is not None and truth.floor is not None:
            out["floor_normal_err_deg"] = M.direction_error_deg(estimate.floor[:3], truth.floor[:3], rotation=A.R)
    if truth.floor is not None:
        up = truth.floor[:3]
    else:
        up = -truth.gravity

    # ---------------------------------------------------------------- people
    pools, people = _people_metrics(pairs, masks, A, truth.floor, up, chunk)
    out["w_mpjpe_mm"] = _pooled(pools["w"])
    out["wa_mpjpe_mm"] = _pooled(pools["wa"])
    out["w_mpjpe_se3_mm"] = _pooled(pools["se3"])
    out["pa_mpjpe_mm"] = _pooled(pools["pa"])
    out["accel_mm"] = _pooled(pools["acc"])
    out["foot_skate_mm"] = _pooled(pools["skate"])
    out["penetration_p95_mm"], out["penetration_mean_mm"] = _penetration(pools["pen"])
    out["people"] = people
    out["meta"] = meta
    return out


# ======================================================================== reporting
def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if isinstance(v, int):
        return str(v)
    return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.1f}"


def format_table(metrics: dict) -> str:
    """A readable table: one row per metric with value, unit and convention, then the
    per-person breakdown (rows = people) and the alignment / scale sources."""
    rows = [("metric", "value", "unit", "convention")]
    chunk = (metrics.get("meta") or {}).get("chunk_frames", 100)
    for key, (unit, conv) in METRIC_INFO.items():
        if key in metrics:
            conv = conv.replace("chunks of 100 frames", f"chunks of {chunk} frames")
            rows.append((key, _fmt(metrics[key]), unit, conv))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    people = metrics.get("people") or {}
    if people:
        cols = ["person", *PERSON_METRICS, "n_frames", "coverage"]
        prow = [cols] + [[pid, *(_fmt(v.get(c)) for c in cols[1:])] for pid, v in people.items()]
        w = [max(len(str(r[i])) for r in prow) for i in range(len(cols))]
        lines += ["", "per person:"]
        lines += ["  ".join(str(c).rjust(x) if i else str(c).ljust(x) for i, (c, x) in enumerate(zip(r, w))) for r in prow]
    meta = metrics.get("meta") or {}
    if meta:
        lines += ["", f"world alignment: {meta.get('alignment')} · scale from: {meta.get('scale_source')} · "
                      f"{meta.get('n_people')} people, {meta.get('n_cameras')} cameras, {meta.get('n_frames')} frames"]
        for k in ("unmatched_truth_people", "unmatched_estimate_people", "unmatched_cameras"):
            if meta.get(k):
                lines.append(f"{k.replace('_', ' ')}: {', '.join(map(str, meta[k]))}")
    return "\n".join(lines)


def main(estimate_path, truth_path, json_path=None) -> dict:
    """Load two Estimate ``.npz`` files, print :func:`format_table`, write the metrics as JSON to
    ``json_path`` (atomically; NaN → null) if given, and return the metrics dict."""
    result = evaluate(Estimate.load(estimate_path), Estimate.load(truth_path))
    print(format_table(result))
    if json_path is not None:
        write_json(json_path, result)
    return result
