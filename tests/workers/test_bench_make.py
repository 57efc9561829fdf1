"""The seeded synthetic test set (workers/bench/make.py): determinism, GT geometry, masks."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from cad_store.frames import rotation_between, view_rotation
from workers.bench.make import (IMAGE_SIZES, contact_sheet, load_test_set, make_sample, make_test_set, project,
                                sample_models)

CATEGORIES = {"bottle", "chair"}
N = 6
SEED = 11


@pytest.fixture(scope="module")
def catalog(tmp_path_factory):
    from cad_store.catalog import Catalog
    from cad_store.default_catalog import seed

    root = tmp_path_factory.mktemp("bench-catalog")
    cat = Catalog(root / "catalog.sqlite", root / "meshes")
    seed(cat, only_categories=CATEGORIES)
    return cat


@pytest.fixture(scope="module")
def two_sets(catalog, tmp_path_factory):
    a = make_test_set(catalog, tmp_path_factory.mktemp("set-a"), N, SEED, progress=False)
    b = make_test_set(catalog, tmp_path_factory.mktemp("set-b"), N, SEED, progress=False)
    return a, b


def test_same_seed_same_gt_and_bytes(two_sets):
    a, b = two_sets
    assert (a / "gt.jsonl").read_text() == (b / "gt.jsonl").read_text()
    for i in range(N):
        assert (a / "images" / f"{i:06d}.jpg").read_bytes() == (b / "images" / f"{i:06d}.jpg").read_bytes()
        assert (a / "masks" / f"{i:06d}.png").read_bytes() == (b / "masks" / f"{i:06d}.png").read_bytes()
    manifest = json.loads((a / "manifest.json").read_text())
    assert manifest["seed"] == SEED and manifest["n"] == N and manifest["categories"] == sorted(CATEGORIES)
    assert manifest["cad_ids"] and manifest["version"]


def test_one_image_regenerates_alone(catalog, two_sets):
    a, _ = two_sets
    models = sample_models(catalog, CATEGORIES)
    jpg, mask, record = make_sample(models, SEED, 3)
    assert jpg == (a / "images" / "000003.jpg").read_bytes()
    assert json.loads(json.dumps(record)) == json.loads((a / "gt.jsonl").read_text().splitlines()[3])


def test_intrinsics_and_records(two_sets):
    records = load_test_set(two_sets[0])
    assert len(records) == N
    for r in records:
        W, H, K = r["width"], r["height"], r["K"]
        assert (W, H) in IMAGE_SIZES and K.shape == (3, 3)
        assert K[0, 0] == K[1, 1] and K[0, 2] == (W - 1) / 2 and K[1, 2] == (H - 1) / 2
        hfov = np.degrees(2 * np.arctan(W / 2 / K[0, 0]))
        assert 45 - 1e-6 <= hfov <= 75 + 1e-6
        img = cv2.imread(str(r["path"]))
        assert img.shape == (H, W, 3)
        if r["params"]["no_object"]:
            assert r["objects"] == []
        for o in r["objects"]:
            assert o["category"] in CATEGORIES and o["pose"].shape == (4, 4)
            assert 0 < o["visible_fraction"] <= 1


def test_mask_matches_bbox(two_sets):
    for r in load_test_set(two_sets[0]):
        mask = cv2.imread(str(r["mask_path"]), cv2.IMREAD_GRAYSCALE)
        assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
        if not r["objects"]:
            assert not mask.any()
            continue
        ys, xs = np.nonzero(mask)
        expect = [xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5]
        np.testing.assert_allclose(r["objects"][0]["bbox"], expect)


def test_gt_pose_projects_hull_onto_bbox(catalog, two_sets):
    models = {m.cad_id: m for m in sample_models(catalog, CATEGORIES)}
    checked = 0
    for r in load_test_set(two_sets[0]):
        for o in r["objects"]:
            m = models[o["cad_id"]]
            T = o["T_cam_from_canon"]
            uv = project(r["K"], T[:3, :3], T[:3, 3], m.hull)
            hull_box = np.r_[uv.min(0), uv.max(0)]
            # The same points in the uploaded model frame, through `pose` (T_cam_from_model).
            X_model = (np.linalg.inv(m.T_canon_from_model) @ np.c_[m.hull, np.ones(len(m.hull))].T).T[:, :3]
            P = o["pose"]
            np.testing.assert_allclose(project(r["K"], P[:3, :3], P[:3, 3], X_model), uv, atol=1e-6)
            b = o["bbox"]
            # The visible mask lies inside the projected hull's box (1.5 px raster slack) ...
            assert b[0] >= hull_box[0] - 1.5 and b[1] >= hull_box[1] - 1.5
            assert b[2] <= hull_box[2] + 1.5 and b[3] <= hull_box[3] + 1.5
            # ... and fills it when nothing occludes the object; the object is inside the image.
            if o["visible_fraction"] > 0.999:
                np.testing.assert_allclose(b, hull_box, atol=2.5)
            assert hull_box[0] >= -1 and hull_box[1] >= -1
            assert hull_box[2] <= r["width"] and hull_box[3] <= r["height"]
            checked += 1
    assert checked >= 3


def test_pose_construction_from_viewpoint_and_ray(two_sets):
    for r in load_test_set(two_sets[0]):
        for o in r["objects"]:
            p = r["params"]
            ray = np.linalg.inv(r["K"]) @ [p["u"], p["v"], 1.0]
            ray /= np.linalg.norm(ray)
            R = rotation_between(np.array([0.0, 0, 1]), ray) @ view_rotation(o["azimuth"], o["elevation"], o["inplane"])
            np.testing.assert_allclose(o["T_cam_from_canon"][:3, :3], R, atol=1e-9)
            np.testing.assert_allclose(o["T_cam_from_canon"][:3, 3], p["distance"] * ray, atol=1e-9)
            assert -20 <= o["inplane"] <= 20 and -30 <= o["elevation"] <= 80


def test_no_object_image_has_empty_objects(two_sets):
    jpg, mask, record = make_sample([], SEED, 0)
    assert record["objects"] == [] and not mask.any() and record["params"]["no_object"]
    img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (record["height"], record["width"], 3) and img.std() > 1  # a real background


def test_contact_sheet(two_sets, tmp_path):
    out = contact_sheet(two_sets[0], tmp_path / "sheet.png", n=N)
    sheet = cv2.imread(str(out))
    assert sheet is not None and sheet.shape[0] > 100 and sheet.shape[1] > 100


def test_pose_table_counts_errors_as_the_paper_and_up_to_symmetry(two_sets):
    """The pose benchmark's metrics on the set's own ground truth: an exact network scores 100 % /
    0 deg; one that turns every object by 180 deg about its up axis scores 0 % / 180 deg as the
    paper counts it, and 100 % / 0 deg up to symmetry for a model that looks the same all round."""
    from types import SimpleNamespace

    from cad_store.symmetry import CONTINUOUS, NO_SYMMETRY, Symmetry
    from workers.bench.pose_eval import evaluate_pose, format_pose_table

    records = load_test_set(two_sets[0])
    truth = {tuple(np.round(o["bbox"], 3)): o for r in records for o in r["objects"]}

    class FromTruth:
        def __init__(self, turn):
            self.turn = turn

        def predict(self, rgb, bbox):
            o = truth[tuple(np.round(bbox, 3))]
            # the turned one also names every object "bottle"
            probs = {o["category"]: 0.9, "bottle": 0.1} if self.turn == 0 else {"bottle": 1.0}
            return SimpleNamespace(angles=((o["azimuth"] + self.turn) % 360, o["elevation"], o["inplane"]),
                                   category_probs=probs)

    ids = {o["cad_id"] for o in truth.values()}
    round_one = sorted(ids)[0]
    syms = {i: Symmetry(CONTINUOUS) if i == round_one else NO_SYMMETRY for i in ids}
    res = evaluate_pose(two_sets[0], {"exact": FromTruth(0.0), "turned": FromTruth(180.0)}, symmetries=syms)
    n_round = sum(o["cad_id"] == round_one for o in truth.values())
    assert res["exact"]["n"] == len(truth)
    assert res["exact"]["plain"]["all_samples"] == pytest.approx((1.0, 0.0), abs=1e-6)
    assert res["turned"]["plain"]["all_samples"] == pytest.approx((0.0, 180.0), abs=1e-6)
    assert res["turned"]["symmetric"]["all_samples"][0] == pytest.approx(n_round / len(truth))
    assert res["exact"]["category_acc"] == 1.0
    n_bottles = sum(o["category"] == "bottle" for o in truth.values())
    assert res["turned"]["category_acc"] == pytest.approx(n_bottles / len(truth))
    table = format_pose_table(res)
    assert "up to the model's symmetry" in table and "| turned |" in table and "exact 100.0 %" in table
