"""estimate() end to end: the round trip on a real render, and bad input -> SPEC error codes."""
import io
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from app.errors import CadposeError, ErrorCode
from app.schemas import EstimateOptions, Intrinsics
from cad_store.catalog import Catalog
from cad_store.frames import geodesic_deg
from tests.scenes import render_scene


@pytest.fixture(scope="module")
def names(small_settings):
    return {m.name: m.cad_id for m in Catalog.from_settings(small_settings).list()}


def _k(scene):
    K = scene.K
    return Intrinsics(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2])


ROUND_TRIPS = [("furniture-kit/chairDesk", 40, 20, 4, 1), ("car-kit/sedan", 215, 12, -5, 4),
               ("house_interior_pack/Chair_2", 300, 25, 0, 2), ("car-kit/van", 210, 30, 3, 3)]


def _round_trip(pipeline, names, name, a, e, i, seed) -> tuple[str, str | None]:
    """-> (what came back: "none" / "category" / "model" / "pose", what went wrong or None)."""
    scene = render_scene(pipeline.catalog, names[name], a, e, i, seed=seed)
    est = pipeline.estimate_detailed(scene.jpeg(), EstimateOptions(intrinsics=_k(scene)))
    res = est.result
    assert res.intrinsics_source == "client" and res.intrinsics.fx == pytest.approx(700.0)
    assert set(res.timings_ms) >= {"decode", "detect", "pose", "retrieve", "fit", "total"}
    if len(res.objects) != 1:
        return "none", f"{name}: {len(res.objects)} objects"
    obj = res.objects[0]
    assert obj.candidates[0].cad_id == obj.cad_id and obj.candidates[0].rank == 1
    if obj.cad_id != names[name]:
        got = "category" if obj.category == pipeline.catalog.get(names[name]).category else "none"
        return got, f"{name}: retrieved {obj.name}"
    # the pose is reported in the model frame: undo the (known) canonical transform to compare
    T_model = np.array(obj.pose)
    T_canon = T_model @ np.linalg.inv(est.objects[0].model.T_canon_from_model)
    rot = geodesic_deg(T_canon[:3, :3], scene.T_cam_from_canon[:3, :3])
    t_err = np.linalg.norm(T_canon[:3, 3] - scene.T_cam_from_canon[:3, 3]) / np.linalg.norm(scene.T_cam_from_canon[:3, 3])
    if rot >= 20 or obj.silhouette_iou <= 0.7 or t_err >= 0.1:
        return "model", f"{name}: rotation {rot:.0f} deg, silhouette IoU {obj.silhouette_iou:.2f}, translation {t_err:.1%}"
    return "pose", None


def test_round_trips_with_the_classical_detector(small_settings, names):
    """The chain itself: right model at the right pose for 3 of the 4 photos (classical detector)."""
    from workers.pipeline import Pipeline
    from workers.stages.detect_classical import ClassicalDetector

    pipeline = Pipeline(settings=small_settings, detector=ClassicalDetector())
    outcomes = [_round_trip(pipeline, names, *c) for c in ROUND_TRIPS]
    assert sum(o == "pose" for o, _ in outcomes) >= 3, [f for _, f in outcomes if f]


def test_round_trips_with_the_shipped_detector(small_pipeline, names):
    """The default (SegNet) pipeline on the same photos: each object found with its category, the
    right model for at least 2 and a full round trip for at least 1. SegNet's masks of these large
    renders are worse than GrabCut's (thin chair parts); on the yardstick it is the better one
    end to end (docs/BENCHMARKS.md)."""
    outcomes = [_round_trip(small_pipeline, names, *c) for c in ROUND_TRIPS]
    got = [o for o, _ in outcomes]
    assert "none" not in got, outcomes
    assert sum(o in ("model", "pose") for o in got) >= 2 and "pose" in got, outcomes


class _SeesNothing:
    """A detector that finds nothing (as SegNet does on an object that blends into the ground)."""
    version = "sees-nothing"

    def detect(self, rgb, max_objects=1, hint_bbox=None, wanted=None):
        return []


def test_classical_fallback_when_the_detector_finds_nothing(small_settings, names):
    from dataclasses import replace

    from workers.config import DEFAULT_CONFIG
    from workers.pipeline import Pipeline

    case = ("car-kit/sedan", 215, 12, -5, 4)
    off = Pipeline(settings=small_settings, detector=_SeesNothing())
    assert _round_trip(off, names, *case)[0] == "none"
    on = Pipeline(settings=small_settings, detector=_SeesNothing(), config=replace(DEFAULT_CONFIG, fallback_detector=True))
    assert _round_trip(on, names, *case)[0] in ("model", "pose")


def test_no_object_photo_succeeds_with_no_objects(small_pipeline):
    buf = io.BytesIO()
    Image.new("RGB", (640, 480), (128, 128, 128)).save(buf, "PNG")
    res = small_pipeline.estimate(buf.getvalue())
    assert res.objects == [] and res.intrinsics_source == "estimated"


def _jpeg(w=640, h=480) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (90, 120, 200)).save(buf, "JPEG")
    return buf.getvalue()


@pytest.mark.parametrize(
    "data,code",
    [
        (_jpeg()[:300], ErrorCode.image_undecodable),
        (b"I am a text file named photo.jpg\n", ErrorCode.unsupported_media_type),
        (_jpeg(1, 1), ErrorCode.image_too_small),
    ],
)
def test_bad_images(small_pipeline, data, code):
    with pytest.raises(CadposeError) as err:
        small_pipeline.estimate(data)
    assert err.value.code == code


def test_bad_options(small_pipeline):
    with pytest.raises(CadposeError) as err:
        small_pipeline.estimate(_jpeg(), EstimateOptions(category="spaceship"))
    assert err.value.code == ErrorCode.unknown_category
    with pytest.raises(CadposeError) as err:
        small_pipeline.estimate(_jpeg(), EstimateOptions(intrinsics=Intrinsics(fx=500, fy=500, cx=3000, cy=200)))
    assert err.value.code == ErrorCode.invalid_intrinsics
    with pytest.raises(CadposeError) as err:
        small_pipeline.estimate(_jpeg(), EstimateOptions(intrinsics=Intrinsics(fx=500, fy=500, cx=320, cy=240,
                                                                               width=1920, height=1080)))
    assert err.value.code == ErrorCode.invalid_intrinsics


def test_several_objects_come_back_ordered_by_score(small_pipeline):
    """A photo of 2-3 catalog objects (the multi-object yardstick's generator) with max_objects=3."""
    from workers.bench.make import sample_models
    from workers.bench.make_multi import make_multi_sample

    models = sample_models(small_pipeline.catalog)
    counts = []
    for index in range(4):
        jpg, _, inst, rec = make_multi_sample(models, seed=11, index=index)
        K = np.asarray(rec["K"])
        res = small_pipeline.estimate(jpg, EstimateOptions(max_objects=3, intrinsics=Intrinsics(
            fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2])))
        assert len(res.objects) <= 3
        scores = [o.score for o in res.objects]
        assert scores == sorted(scores, reverse=True)
        counts.append(len(res.objects))
    assert max(counts) >= 2, counts  # more than one object is found and returned


def test_fused_scorer_places_candidates_and_returns_alternatives(small_pipeline, names):
    from app.schemas import Scorer

    scene = render_scene(small_pipeline.catalog, names["car-kit/sedan"], 215, 12, -5, seed=4)
    est = small_pipeline.estimate_detailed(scene.jpeg(), EstimateOptions(intrinsics=_k(scene), scorer=Scorer.fused))
    obj = est.result.objects[0]
    assert obj.category == "car" and 0.0 <= obj.confidence <= 1.0
    assert obj.score == pytest.approx(obj.confidence, abs=1e-3)  # the fused score is the calibrated confidence
    scores = [c.score for c in obj.candidates]
    assert scores == sorted(scores, reverse=True) and obj.candidates[0].cad_id == obj.cad_id
    # the answer was placed and refined: its silhouette agrees with the detection
    assert obj.silhouette_iou > 0.8
    # alternatives: other placed models and/or the model from another view, each a full pose
    assert obj.alternatives
    for alt in obj.alternatives:
        assert np.array(alt.pose).shape == (4, 4) and 0.0 <= alt.silhouette_iou <= 1.0 and 0.0 <= alt.score <= 1.0
        R = np.array(alt.pose)[:3, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-4)
    assert [a.score for a in obj.alternatives] == sorted((a.score for a in obj.alternatives), reverse=True)
    assert obj.symmetry_order == 1  # a car has no rotational symmetry


def test_stages_are_reported_in_order(small_pipeline, names):
    from app.schemas import JobStage

    scene = render_scene(small_pipeline.catalog, names["car-kit/van"], 210, 30, 3, seed=3)
    seen = []
    small_pipeline.estimate_detailed(scene.jpeg(), EstimateOptions(intrinsics=_k(scene)), on_stage=seen.append)
    assert seen == [JobStage.detect, JobStage.pose, JobStage.retrieve, JobStage.fit]


def test_bench_multi_matches_answers_to_true_objects(small_pipeline, tmp_path):
    from workers.bench.make_multi import make_multi_set
    from workers.bench.multi_eval import evaluate_multi, multi_tables

    set_dir = make_multi_set(small_pipeline.catalog, tmp_path / "multi", 4, 3, progress=False)
    res = evaluate_multi(set_dir, small_pipeline)
    n_true = sum(p["n_gt"] for p in res["photos"])
    assert len(res["objects"]) == n_true >= 8 and len(res["photos"]) == 4
    found = [o for o in res["objects"] if o["found"]]
    # several objects per photo come back and line up with the true ones (the multi-object set is
    # hard: SegNet finds 57 % of its objects, docs/BENCHMARKS.md)
    assert sum(p["n_pred"] >= 2 for p in res["photos"]) >= 2 and len(found) >= n_true // 3, res["photos"]
    assert all(0 <= o["rot_err"] <= 180 and o["t_rel"] >= 0 for o in found)
    assert sum(o["category_ok"] for o in found) >= len(found) // 2
    assert all(p["matched"] <= min(p["n_gt"], p["n_pred"]) for p in res["photos"])
    table = multi_tables(res)
    assert "| found (box IoU >= 0.5) |" in table and "photos with" in table


class _WrongCategory:
    """The shipped detector, but sure of a wrong category (as SegNet is for some objects)."""

    def __init__(self, detector, category: str):
        self.detector, self.category = detector, category
        self.version, self.categories = detector.version, detector.categories

    def detect(self, rgb, max_objects=1, hint_bbox=None, wanted=None):
        from dataclasses import replace

        return [replace(i, category=self.category, category_probs={self.category: 1.0})
                for i in self.detector.detect(rgb, max_objects, hint_bbox, wanted)]


def test_identity_category_searched_when_the_detector_names_another(small_pipeline, small_settings, names):
    """config.identity_category_min: the identity cue's likely category is searched beside the
    detector's, so a detection the detector misnames can still get its model."""
    from dataclasses import replace

    from workers.config import DEFAULT_CONFIG
    from workers.pipeline import Pipeline

    name = "car-kit/sedan"
    wrong = next(c for c in small_pipeline.catalog.categories() if c != small_pipeline.catalog.get(names[name]).category)
    detector = _WrongCategory(small_pipeline.detector, wrong)
    base = replace(DEFAULT_CONFIG, category_fusion="detector")
    off = Pipeline(settings=small_settings, detector=detector, config=replace(base, identity_category_min=1.1))
    assert _round_trip(off, names, name, 215, 12, -5, 4)[0] == "none"
    on = Pipeline(settings=small_settings, detector=detector, config=replace(base, identity_category_min=0.5))
    assert _round_trip(on, names, name, 215, 12, -5, 4)[0] in ("model", "pose")


def test_contenders_are_the_first_objects_and_close_runners_up():
    """config.contest_extra (one object asked for) and contest_extra_several: proposals after the
    first max_objects also get retrieved when their verification score (silhouette IoU x
    objectness) is within contest_ratio of the first's."""
    from types import SimpleNamespace

    from workers.config import DEFAULT_CONFIG
    from workers.pipeline import contest

    def proposal(score, iou):
        return (SimpleNamespace(score=score), [SimpleNamespace(iou=iou)], None, [])

    verified = [proposal(0.8, 0.9), proposal(0.7, 0.8), proposal(0.5, 0.5), proposal(0.6, 0.5)]  # 0.72 .56 .25 .30

    def contenders(max_objects, **cfg):
        return [verified.index(v) for v in contest(verified, max_objects, replace(DEFAULT_CONFIG, **cfg))]

    assert contenders(1, contest_extra=0) == [0]  # off
    assert contenders(1, contest_extra=1, contest_ratio=0.6) == [0, 1]  # 0.56 >= 0.6 x 0.72
    assert contenders(1, contest_extra=1, contest_ratio=0.8) == [0]  # 0.56 < 0.576
    assert contenders(1, contest_extra=3, contest_ratio=0.4) == [0, 1, 3]  # 0.25 < 0.288 <= 0.30
    assert contenders(2, contest_extra_several=1, contest_ratio=0.1) == [0, 1, 2]
    assert contenders(2, contest_extra=0, contest_extra_several=2, contest_ratio=0.1) == [0, 1, 2, 3]
    assert contenders(2, contest_extra=2, contest_extra_several=0, contest_ratio=0.1) == [0, 1]  # several: its own count
    assert contenders(4, contest_extra_several=2, contest_ratio=0.1) == [0, 1, 2, 3]  # nothing left to contest
    assert contenders(1) == [0, 1]  # the defaults: two runners-up asked for one; the third (0.25) is below 0.7 x 0.72


def test_contest_returns_max_objects_best_scored(small_pipeline):
    """On photos of 2-3 objects asked for one, a runner-up contests the first proposal: still one
    object comes back, scored at least as well as the first proposal's alone (it is completed the
    same way), and on some photo a runner-up wins."""
    from workers.bench.make import sample_models
    from workers.bench.make_multi import make_multi_sample
    from workers.nets.weights import SHIPPED_DIR
    from workers.pipeline import Pipeline
    from workers.stages.detect import make_detector

    # SegNet v4, on whose proposals these photos were chosen (v6 ranks their first proposal right)
    v4 = make_detector(small_pipeline.settings.model_copy(update={"detector_weights": SHIPPED_DIR / "segnet-v4.safetensors"}))

    def with_contest(extra):
        return Pipeline(small_pipeline.settings, replace(small_pipeline.config, contest_extra=extra, contest_ratio=0.0),
                        catalog=small_pipeline.catalog, cache=small_pipeline.cache, detector=v4)

    first_only, contest = with_contest(0), with_contest(2)
    models = sample_models(small_pipeline.catalog)
    changed = 0
    for index in (7, 8):  # with SegNet v4, the runner-up wins on the second (and on 1 of 40 photos)
        jpg, _, _, rec = make_multi_sample(models, seed=11, index=index)
        K = np.asarray(rec["K"])
        options = EstimateOptions(max_objects=1, intrinsics=Intrinsics(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2]))
        plain, res = first_only.estimate(jpg, options), contest.estimate(jpg, options)
        assert len(plain.objects) == len(res.objects) == 1
        assert res.objects[0].score >= plain.objects[0].score - 1e-9
        changed += res.objects[0].bbox != plain.objects[0].bbox
    assert changed >= 1


class _Fragmented:
    """A detector that cuts the object in two: the top and bottom halves of the true mask (as
    SegNet does to some chairs), the top one scored higher; with slab=True, the whole mask and
    a touching slab below it instead (a neighbouring blob)."""

    def __init__(self, mask: np.ndarray, categories, slab: bool = False):
        self.mask, self.categories, self.version, self.slab = mask, list(categories), "fragmented", slab

    def detect(self, rgb, max_objects=1, hint_bbox=None, wanted=None):
        from cad_store.views import mask_bbox
        from workers.stages.detect import Instance

        ys, xs = np.nonzero(self.mask.any(1))[0], np.nonzero(self.mask.any(0))[0]
        cut = (ys[0] + ys[-1]) // 2
        top, bottom = self.mask.copy(), self.mask.copy()
        top[cut:], bottom[:cut] = False, False
        if self.slab:
            top, bottom = self.mask, np.zeros_like(self.mask)
            bottom[ys[-1] + 1:ys[-1] + 1 + (ys[-1] - ys[0]) // 3, max(0, xs[0] - 40):xs[-1] + 40] = True
        probs = {c: float(c == "chair") for c in self.categories}
        return [Instance(mask_bbox(m), m, s, "chair", probs) for m, s in ((top, 0.9), (bottom, 0.8))][:max_objects]


def test_touching_fragments_are_verified_united(small_pipeline, small_settings, names):
    """config.fragment_gap: an object the detector cut in two comes back whole, because the two
    touching proposals' union looks more like a catalog model than either half; a blob touching
    a whole object is not joined to it (real renders)."""
    from workers.pipeline import Pipeline

    name = "furniture-kit/chairDesk"
    scene = render_scene(small_pipeline.catalog, names[name], 40, 20, 4, seed=1)
    detector = _Fragmented(scene.mask, small_pipeline.detector.categories)
    options = EstimateOptions(intrinsics=_k(scene))
    results = {}
    for gap in (-1.0, 0.01):
        pipe = Pipeline(settings=small_settings, detector=detector,
                        config=replace(small_pipeline.config, fragment_gap=gap))
        est = pipe.estimate_detailed(scene.jpeg(), options)
        assert len(est.objects) == 1
        results[gap] = est.objects[0]
    whole = np.count_nonzero(scene.mask)
    assert np.count_nonzero(results[-1.0].instance.mask) < 0.7 * whole  # off: the answer is one half
    assert np.array_equal(results[0.01].instance.mask, scene.mask)  # on: the union wins verification
    assert results[0.01].silhouette_iou > results[-1.0].silhouette_iou + 0.1
    assert results[0.01].best.cad_id == names[name]
    # a whole object and a blob touching it: their union looks less like a model than the object
    slab = Pipeline(settings=small_settings, detector=_Fragmented(scene.mask, small_pipeline.detector.categories, slab=True),
                    config=replace(small_pipeline.config, fragment_gap=0.01))
    (obj,) = slab.estimate_detailed(scene.jpeg(), options).objects
    assert np.array_equal(obj.instance.mask, scene.mask)
    # asked for several: the halves' union beats both (fragment_margin) and the halves, inside it,
    # are not answered again (duplicate_overlap); the slab's union with the object is not kept
    several = EstimateOptions(intrinsics=_k(scene), max_objects=3)
    halves = Pipeline(settings=small_settings, detector=detector, config=replace(small_pipeline.config, fragment_gap=0.01))
    objs = halves.estimate_detailed(scene.jpeg(), several).objects
    assert np.array_equal(objs[0].instance.mask, scene.mask) and len(objs) == 1
    objs = slab.estimate_detailed(scene.jpeg(), several).objects
    assert any(np.array_equal(o.instance.mask, scene.mask) for o in objs)
    assert not any(np.count_nonzero(o.instance.mask) > np.count_nonzero(scene.mask) for o in objs)


def test_ready_models_meshes_are_registered_when_the_catalog_loads(small_pipeline, small_settings, monkeypatch):
    """settings.preload_meshes: a worker registers every ready model's mesh with its renderer
    when it loads the catalog, so no job pays a first-use mesh load; off, none is loaded up front.
    (small_pipeline first: the identity cue's bank is then on disk and asks for no mesh.)"""
    from workers.pipeline import Pipeline

    register = Pipeline.ensure_render_model
    for preload in (True, False):
        asked = []
        monkeypatch.setattr(Pipeline, "ensure_render_model", lambda self, cad_id: (asked.append(cad_id), register(self, cad_id)))
        pipe = Pipeline(settings=small_settings.model_copy(update={"preload_meshes": preload}))
        assert len(pipe.cache.models) >= 6
        assert sorted(asked) == (sorted(pipe.cache.models) if preload else [])
    assert all(pipe._renderer.has_model(c) for c in pipe.cache.models)
