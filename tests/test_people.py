"""trophies_graph.init.participants (participants, ids, bystanders) and pipeline.uncalibrated (people
matched without camera poses), on detections made from the synthetic two-person scene, whose
truth says which detection is whom.

The detector order is shuffled per camera and frame (a detector numbers people as it finds
them), one camera's view of a person has left and right exchanged for a stretch (a detector seeing
a person from behind), a bystander stands in one camera only, and a third person far outside the
rig is seen by two cameras.
"""

from __future__ import annotations

import numpy as np
import pytest

from trophies_graph import synth
from trophies_graph.body.layouts import mirror_index
from trophies_graph.camera import project
from trophies_graph.errors import InputError

T = 24


@pytest.fixture(scope="module")
def scene():
    """static4-2p with the cameras at their true poses (the preset's rig calibration is off by
    design, 1–2° and 5–10 cm)."""
    import dataclasses

    from trophies_graph.session import CameraPoses

    sc = synth.generate("static4-2p", seed=3, frames=T, outlier_rate=0.0, miss_rate=0.0)
    cams = tuple(dataclasses.replace(c, poses=(CameraPoses("calibration", sc.truth.w_T_c[0, i], 1e-3, 1e-3),))
                 for i, c in enumerate(sc.session.cameras))
    return dataclasses.replace(sc, session=dataclasses.replace(sc.session, cameras=cams))


def detections(scene, *, mirrored=True, bystander=True, outsider=True, seed=0):
    """(keypoints (C, T, P, K, 3), truth (C, T, P) person index or −1 for others)."""
    s = scene.session
    C, _, H, K, _ = s.uv.shape
    rng = np.random.default_rng(seed)
    P = H + 2
    kp = np.full((C, T, P, K, 3), np.nan)
    truth = np.full((C, T, P), -9)
    perm = np.asarray(mirror_index(s.layout))
    for c in range(C):
        for t in range(T):
            order = rng.permutation(H)
            for slot, h in enumerate(order):
                uv, cf = s.uv[c, t, h].copy(), s.conf[c, t, h].copy()
                if mirrored and c == 1 and h == 0 and 5 <= t < 15:
                    uv, cf = uv[perm], cf[perm]
                kp[c, t, slot, :, :2] = uv
                kp[c, t, slot, :, 2] = np.where(np.isfinite(uv[:, 0]), np.maximum(cf, 0.9), np.nan)
                truth[c, t, slot] = h
    cams = s.cameras
    # a bystander seen by camera 2 only: person 1's pixels played backwards, smaller, shifted aside
    if bystander:
        for t in range(T):
            uv = 0.6 * s.uv[2, T - 1 - t, 1] + np.array([250.0, 200.0])
            kp[2, t, H, :, :2] = uv
            kp[2, t, H, :, 2] = 0.9
            truth[2, t, H] = -1
    # a third person beyond the rig (outside the capture volume: behind cameras 1 and 2), seen by cameras 0 and 3
    if outsider:
        X = scene.extras["keypoints_world"][0] + np.array([0.0, -7.0, 0.0])      # (T, K, 3)
        for c in (0, 3):
            for t in range(T):
                pr = project(cams[c].intrinsics, cams[c].w_T_c, X[t])
                kp[c, t, H + 1, :, :2] = np.where(pr.valid[:, None], pr.uv, np.nan)
                kp[c, t, H + 1, :, 2] = np.where(pr.valid, 0.9, np.nan)
                truth[c, t, H + 1] = -2
    return kp, truth


def test_participants_have_stable_ids_and_bystanders_are_listed(scene):
    from trophies_graph.init.participants import find_people

    kp, truth = detections(scene)
    s = scene.session
    pp = find_people(kp, s.cameras, layout=s.layout, fps=30.0)
    assert pp.ids == ("p0", "p1")
    idx = pp.association.index                                     # (C, T, H)
    # each participant's detections all come from one true person, in every camera and frame
    who = []
    for h in range(2):
        ok = idx[:, :, h] >= 0
        src = np.take_along_axis(truth, np.maximum(idx[:, :, h], 0)[..., None], axis=2)[..., 0][ok]
        assert len(set(src.tolist())) == 1 and src[0] in (0, 1)
        who.append(int(src[0]))
        assert ok.sum(0).min() >= 3                                 # seen by ≥ 3 of 4 cameras in every frame
    assert sorted(who) == [0, 1]
    # the mirrored stretch was put right: its keypoints are the true ones again
    h0 = who.index(0)
    t = np.arange(5, 15)
    np.testing.assert_allclose(pp.association.uv[1, t, h0], s.uv[1, t, 0], atol=1e-9, equal_nan=True)
    assert pp.info["views_mirrored"] >= 8
    # bystanders: camera 2's one-camera person and the far person in cameras 0 and 3
    by = {(b["camera"], b["reason"]): b for b in pp.bystanders}
    one = by[("cam2", "seen by one camera only")]
    assert one["frames"] == list(range(T))
    far = [b for b in pp.bystanders if b["reason"] == "outside the capture volume"]
    assert sorted(b["camera"] for b in far) == ["cam0", "cam3"]
    assert all(b["seen_by"] == ["cam0", "cam3"] and len(b["frames"]) >= T - 2 for b in far)
    # the flags agree with the truth
    assert (pp.bystander_detections == (truth < 0) & np.isfinite(kp[..., 0]).any(-1)).all()
    assert pp.warnings == []


def test_a_detector_jumping_between_people_is_repaired(scene):
    """Camera 3's detections swap identity half way (a tracker jumping to the other person, and
    the detector order fixed): the participants still follow the true people."""
    from trophies_graph.init.participants import find_people

    kp, truth = detections(scene, mirrored=False, bystander=False, outsider=False)
    half = T // 2
    kp[3, half:, :2] = kp[3, half:][:, [1, 0]]
    truth[3, half:, :2] = truth[3, half:][:, [1, 0]]
    pp = find_people(kp, scene.session.cameras, layout=scene.session.layout, fps=30.0)
    assert pp.n_people == 2
    for h in range(2):
        idx = pp.association.index[:, :, h]
        src = np.take_along_axis(truth, np.maximum(idx, 0)[..., None], axis=2)[..., 0][idx >= 0]
        assert len(set(src.tolist())) == 1


def test_limits_and_warnings(scene):
    from trophies_graph.init.participants import find_people

    kp, _ = detections(scene, mirrored=False, bystander=False, outsider=False)
    kp[:, 7] = np.nan                                               # nobody in frame 7
    kp[2] = np.nan                                                  # camera 2 never sees anyone
    pp = find_people(kp, scene.session.cameras, layout=scene.session.layout, fps=30.0, max_people=1)
    assert pp.n_people == 1
    text = " | ".join(pp.warnings)
    assert "more people than max_people=1: a person seen by cam0, cam1, cam3 in frames 0-6, 8-23" in text
    assert "frames with no participant in any camera: 7" in text
    assert "camera 'cam2' never sees a participant (no detection at all)" in text
    over = [b for b in pp.bystanders if b["reason"] == "over max_people=1"]
    assert sorted(b["camera"] for b in over) == ["cam0", "cam1", "cam3"]
    with pytest.raises(InputError, match="max_people: a positive integer"):
        find_people(kp, scene.session.cameras, max_people=0)
    with pytest.raises(InputError, match="at least 2 calibrated cameras"):
        find_people(kp[:1], scene.session.cameras[:1])


def test_people_without_camera_poses(scene):
    """The epipolar matching groups the 2D tracks of each true person across the four views."""
    from trophies_graph.detect.frontend import raw_from_openpose
    from trophies_graph.io import Calibration
    from trophies_graph.io.openpose import OpenPoseDetections
    from trophies_graph.pipeline.uncalibrated import associate_uncalibrated, tracks_2d

    kp, truth = detections(scene, mirrored=False, bystander=True, outsider=False)
    s = scene.session
    C = s.n_cameras
    n = np.isfinite(kp[..., 0]).any(-1).sum(-1)
    dets = OpenPoseDetections(s.camera_names, s.layout, kp, n, tuple(() for _ in range(C)), np.arange(T))
    tid = tracks_2d(kp)
    for c in range(C):   # one 2D track per true person per camera, despite the shuffled order
        for h in range(2):
            assert len(set(tid[c][truth[c] == h].tolist())) == 1
    cal = Calibration(s.camera_names, [c.intrinsics for c in s.cameras], np.stack([c.w_T_c for c in s.cameras]))
    raw = raw_from_openpose(dets, cal, fps=30.0)
    sess, _ = associate_uncalibrated(raw, min_inliers=30)
    assert len(sess.people) == 2 and all(not c.poses for c in sess.cameras)
    for h in range(2):  # each group is one true person
        found = set()
        for c in range(C):
            for t in range(T):
                u = sess.uv[c, t, h]
                if np.isfinite(u).any():
                    j = int(np.flatnonzero([np.allclose(u, kp[c, t, p, :, :2], equal_nan=True)
                                            for p in range(kp.shape[2])])[0])
                    found.add(int(truth[c, t, j]))
        assert len(found) == 1 and found <= {0, 1}
