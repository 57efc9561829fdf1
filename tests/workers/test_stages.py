"""Each stage on real renders of the small test catalog (tests/conftest.py)."""
import numpy as np
import pytest

from app.schemas import PAPER_SCORERS, Scorer
from cad_store.bins import view_of
from cad_store.cache import RenderCache
from cad_store.catalog import Catalog
from cad_store.frames import geodesic_deg, rot_z, view_rotation
from cad_store.views import mask_bbox
from tests.scenes import render_scene
from workers.config import DEFAULT_CONFIG
from workers.stages.fit import fit_pose
from workers.stages.pose import estimate_rotation
from workers.stages.retrieve import make_query, retrieve


@pytest.fixture(scope="module")
def env(small_settings):
    catalog = Catalog.from_settings(small_settings)
    cache = RenderCache(small_settings.cache_dir)
    cache.load(catalog.list())
    by_name = {m.name: m.cad_id for m in catalog.list()}
    return catalog, cache, by_name


CASES = [("furniture-kit/chairDesk", 40, 20, 4), ("car-kit/sedan", 130, 10, -6), ("house_interior_pack/Chair_2", 300, 25, 0)]


@pytest.mark.parametrize("name,a,e,i", CASES)
def test_pose_stage_finds_the_view(env, name, a, e, i):
    catalog, cache, by_name = env
    scene = render_scene(catalog, by_name[name], a, e, i)
    hyps = estimate_rotation(scene.mask, cache, cache.categories(), DEFAULT_CONFIG)
    assert hyps[0].iou > 0.6
    # the true view is among the top hypotheses of the true model (within a bin)
    truth = view_rotation(a, e, i)
    best_err = min(geodesic_deg(rot_z(h.inplane) @ view_rotation(h.azimuth, h.elevation, 0), truth)
                   for h in hyps[:5] if h.cad_id == scene.cad_id)
    assert best_err < 20


def test_pose_stage_with_a_view_prior_searches_only_its_views(env):
    from cad_store import bins
    from workers.stages.pose_net import ViewPrior

    catalog, cache, by_name = env
    name, a, e, i = CASES[0]
    scene = render_scene(catalog, by_name[name], a, e, i)
    views = tuple(bins.neighbours(view_of(a, e), 1))
    prior = ViewPrior(angles=(a, e, i), views=views, mass=0.9, category_probs=None)
    hyps = estimate_rotation(scene.mask, cache, cache.categories(), DEFAULT_CONFIG, prior)
    assert hyps and all(h.view in views for h in hyps)
    assert all(abs(h.inplane - i) <= DEFAULT_CONFIG.prior_inplane_range + DEFAULT_CONFIG.coarse_inplane_step for h in hyps)
    assert hyps[0].cad_id == scene.cad_id or hyps[0].iou > 0.6
    # a wrong prior (the opposite azimuth) cannot produce the true view
    wrong = ViewPrior(angles=(a + 180, e, i), views=tuple(bins.neighbours(view_of(a + 180, e), 1)), mass=0.9,
                      category_probs=None)
    assert all(h.view not in views for h in estimate_rotation(scene.mask, cache, cache.categories(), DEFAULT_CONFIG, wrong))


def test_prior_search_scores_its_views_as_the_full_search_does(env):
    """The prior compares only its views (a gather of the templates): each hypothesis it returns
    carries the IoU the full search gives that model, view and angle."""
    from dataclasses import replace

    from cad_store import bins
    from workers.stages.pose import silhouette_index
    from workers.stages.pose_net import ViewPrior

    catalog, cache, by_name = env
    name, a, e, i = CASES[1]
    scene = render_scene(catalog, by_name[name], a, e, i)
    cats = cache.categories()
    prior = ViewPrior(angles=(a, e, i), views=tuple(bins.neighbours(view_of(a, e), 1)), mass=0.9, category_probs=None)
    coarse_only = replace(DEFAULT_CONFIG, refine_top=0)  # coarse angles: no fine in-plane step after the search
    hyps = estimate_rotation(scene.mask, cache, cats, coarse_only, prior)
    index = silhouette_index(cache, cats)
    from cad_store.views import SilhouetteQuery

    query = SilhouetteQuery(scene.mask, index.size)
    assert len(hyps) > 3
    for h in hyps:
        flat = [m.cad_id for m in index.models].index(h.cad_id) * bins.N_VIEWS + h.view
        full = index.iou(query.at([-h.inplane]))[0, flat]
        assert h.iou == pytest.approx(float(full), abs=1e-5)


@pytest.mark.parametrize("name,a,e,i", CASES)
def test_retrieve_ranks_the_true_model_first(env, name, a, e, i):
    catalog, cache, by_name = env
    scene = render_scene(catalog, by_name[name], a, e, i, seed=3)
    category = catalog.get(scene.cad_id).category
    hyps = estimate_rotation(scene.mask, cache, [category], DEFAULT_CONFIG)
    q = make_query(scene.rgb, scene.mask, mask_bbox(scene.mask), cache.params.crop_size, cache.params.feature_kind)
    ranked = retrieve(q, hyps, cache, [category], DEFAULT_CONFIG)
    assert set(ranked) == set(PAPER_SCORERS)  # the fused scorer is the pipeline's (it renders)
    for scorer in PAPER_SCORERS:
        assert ranked[scorer][0].cad_id == scene.cad_id
        assert ranked[scorer][0].inliers >= DEFAULT_CONFIG.min_inliers
    assert len(ranked[Scorer.sm_at]) == 3  # one entry per candidate of the category


def test_fit_stage_recovers_depth_with_known_K(env):
    catalog, cache, by_name = env
    cad_id = by_name["car-kit/van"]
    scene = render_scene(catalog, cad_id, 60, 15, 0, centre=(300, 250))
    R_true_virtual = view_rotation(60, 15, 0)
    fit = fit_pose(cache.models[cad_id].hull, R_true_virtual, mask_bbox(scene.mask), (800, 600), scene.K,
                   DEFAULT_CONFIG)
    t, t_gt = fit.T_cam_from_canon[:3, 3], scene.T_cam_from_canon[:3, 3]
    assert np.linalg.norm(t - t_gt) / np.linalg.norm(t_gt) < 0.05
    assert geodesic_deg(fit.T_cam_from_canon[:3, :3], scene.T_cam_from_canon[:3, :3]) < 1.0  # ray correction
    assert fit.iou > 0.9 and not fit.f_estimated


def test_fit_stage_estimates_focal_without_K(env):
    catalog, cache, by_name = env
    cad_id = by_name["car-kit/van"]
    scene = render_scene(catalog, cad_id, 60, 15, 0, centre=(400, 300))
    fit = fit_pose(cache.models[cad_id].hull, view_rotation(60, 15, 0), mask_bbox(scene.mask), (800, 600), None,
                   DEFAULT_CONFIG)
    assert fit.f_estimated and fit.iou > 0.85
    # f and depth are ambiguous from one photo, but their ratio (the object's image size) is not
    ratio = fit.K[0, 0] / fit.T_cam_from_canon[2, 3]
    ratio_gt = scene.K[0, 0] / scene.T_cam_from_canon[2, 3]
    assert abs(ratio / ratio_gt - 1) < 0.1


def test_rotation_network_stage_on_a_real_render(env):
    """The shipped PoseNet on a render: a view prior inside the cache's grid and the category."""
    from cad_store import bins
    from workers.stages.pose_net import PoseNetStage, default_weights

    catalog, cache, by_name = env
    stage = PoseNetStage(default_weights(), device="cpu")
    scene = render_scene(catalog, by_name["car-kit/sedan"], 130, 10, -6)
    prior = stage.predict(scene.rgb, mask_bbox(scene.mask))
    assert prior.views and all(0 <= v < bins.N_VIEWS for v in prior.views)
    assert 0 < prior.mass <= 1 and -180 <= prior.angles[2] < 180
    assert abs(sum(prior.category_probs.values()) - 1) < 1e-4
    assert max(prior.category_probs, key=prior.category_probs.get) == "car"
    # v2 gets cars to ~10 deg median on the yardstick: this clear side view must be close
    az_err = abs((prior.angles[0] - 130 + 180) % 360 - 180)
    assert az_err < 30 and abs(prior.angles[1] - 10) < 20, prior.angles


def test_category_fusion_multiplies_the_two_beliefs(small_pipeline):
    from dataclasses import replace

    from workers.stages.detect import Instance
    from workers.stages.pose_net import ViewPrior

    inst = Instance((0, 0, 10, 10), np.ones((10, 10), bool), 0.9, "chair", {"chair": 0.6, "car": 0.4})
    pred = ViewPrior((0.0, 0.0, 0.0), (0,), 0.1, {"chair": 0.2, "car": 0.8})
    fused = small_pipeline._fuse_categories(inst, pred)
    # product 0.12 vs 0.32 -> normalised 0.2727 / 0.7273 (by hand)
    assert fused.category == "car" and fused.category_probs["car"] == pytest.approx(0.32 / 0.44)
    small_pipeline.config = replace(small_pipeline.config, category_fusion="detector")
    try:
        assert small_pipeline._fuse_categories(inst, pred) is inst
    finally:
        small_pipeline.config = replace(small_pipeline.config, category_fusion="product")


def test_silhouette_indices_are_reused_and_bounded(env, monkeypatch):
    """One index per category set, reused while it stays among the MAX_INDICES most recently
    used; older ones are dropped, so a long-running worker's memory stays bounded."""
    from workers.stages import pose

    _, cache, _ = env
    cats = sorted({m.category for m in cache.models.values()})
    assert len(cats) >= 2
    monkeypatch.setattr(pose, "MAX_INDICES", 2)
    monkeypatch.setattr(pose, "_INDEX", type(pose._INDEX)())
    first = pose.silhouette_index(cache, [cats[0]])
    assert pose.silhouette_index(cache, [cats[0]]) is first  # reused
    pose.silhouette_index(cache, [cats[1]])
    pose.silhouette_index(cache, cats[:2])
    assert len(pose._INDEX) == 2  # the oldest (cats[0] alone) dropped ...
    again = pose.silhouette_index(cache, [cats[0]])
    assert again is not first and again.models == first.models  # ... and rebuilt the same
