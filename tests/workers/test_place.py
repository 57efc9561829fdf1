"""Place stage on a real render: each candidate is placed from the start that fits the mask best."""
from dataclasses import replace

import cv2
import numpy as np
import pytest

from cad_store.bins import view_of
from cad_store.cache import RenderCache
from cad_store.catalog import Catalog
from cad_store.frames import geodesic_deg, view_rotation
from cad_store.render import get_renderer
from cad_store.views import mask_bbox
from tests.scenes import render_scene
from workers.config import DEFAULT_CONFIG
from workers.stages.decode import decode_image
from workers.stages.detect import Instance
from workers.stages.place import Placer, virtual_rotation
from workers.stages.retrieve import CandidateScore


@pytest.fixture(scope="module")
def placed_scene(small_settings):
    catalog = Catalog.from_settings(small_settings)
    cache = RenderCache(small_settings.cache_dir)
    cache.load(catalog.list())
    cad_id = next(m.cad_id for m in catalog.list() if m.name == "car-kit/sedan")
    scene = render_scene(catalog, cad_id, 130, 10, -6)
    img = decode_image(scene.jpeg(), small_settings)
    mask = cv2.resize(scene.mask.astype(np.uint8), (img.width, img.height), interpolation=cv2.INTER_NEAREST) > 0
    inst = Instance(mask_bbox(mask), mask, 1.0, "car")

    def ensure(cad_id):
        if not get_renderer().has_model(cad_id):
            get_renderer().add_model(cad_id, catalog.load_prepared(catalog.get(cad_id)).parts)

    def placer(config=DEFAULT_CONFIG):
        return Placer(get_renderer(), cache, config, ensure, img, inst, scene.K)

    # the feature view that matched is the car's other side (azimuth + 180: a mirrored silhouette
    # of about the same outline), the network's rotation is the true one
    back = CandidateScore(cad_id, "car", "sedan", view_of(310, 10), -6.0, 12, 0.5, 6.0, None)
    return scene, placer, back


def test_the_start_that_fits_the_mask_best_is_kept(placed_scene):
    scene, placer, back = placed_scene
    network = {"network": view_rotation(131, 12, -5)}
    alone, fit_alone = placer().place(back)
    both, fit_both = placer().place(back, network)
    assert alone.start == "feature" and both.start == "network"
    assert both.refined_iou > alone.refined_iou + 0.05 and both.refined_iou > 0.8
    R_true = virtual_rotation(scene.T_cam_from_canon)
    assert geodesic_deg(virtual_rotation(fit_both.T_cam_from_canon), R_true) < 5.0
    assert geodesic_deg(virtual_rotation(fit_alone.T_cam_from_canon), R_true) > 150.0


def test_a_start_left_out_of_the_config_is_not_tried(placed_scene):
    _, placer, back = placed_scene
    network = {"network": view_rotation(131, 12, -5)}
    c, _ = placer(replace(DEFAULT_CONFIG, place_starts=("feature",))).place(back, network)
    assert c.start == "feature"
    c, fit = placer(replace(DEFAULT_CONFIG, place_starts=("network",))).place(back, network)
    assert c.start == "network" and c.refined_iou > 0.8


def test_the_network_weight_trades_fit_for_agreement_with_the_network(placed_scene):
    """Scored by IoU less place_network_weight per 30 deg from the network's rotation: with no
    weight the true feature view wins over a network 25 deg off; a heavy weight picks the network."""
    scene, placer, _ = placed_scene
    true_view = CandidateScore(placed_scene[2].cad_id, "car", "sedan", view_of(130, 10), -6.0, 12, 0.5, 6.0, None)
    network = {"network": view_rotation(155, 10, -6)}
    c0, _ = placer(replace(DEFAULT_CONFIG, place_network_weight=0.0)).place(true_view, network)
    c1, _ = placer(replace(DEFAULT_CONFIG, place_network_weight=1.0)).place(true_view, network)
    assert c0.start == "feature" and c1.start == "network"


def test_the_true_model_looks_more_like_the_photo_than_a_near_twin(placed_scene):
    """The appearance scores of the fused scorer on a real render: the sedan placed at its true view
    against another car of the kit (the van) placed at the same view, both from the same photo."""
    from workers.stages.rerank import logit

    scene, placer, _ = placed_scene
    cache = placer().cache
    van_id = next(i for i, m in cache.models.items() if m.name == "car-kit/van")
    sedan = CandidateScore(placed_scene[2].cad_id, "car", "sedan", view_of(130, 10), -6.0, 12, 0.5, 6.0, None)
    van = replace(sedan, cad_id=van_id, name="van")
    s, _ = placer().place(sedan)
    v, _ = placer().place(van)
    assert s.lab > v.lab and s.hist > v.hist and s.hog > 0.5
    assert logit(s, DEFAULT_CONFIG.fused_weights) > logit(v, DEFAULT_CONFIG.fused_weights)


def test_tiled_silhouettes_place_and_polish_as_one_render_each(placed_scene):
    """config.tiled_silhouettes (a step's silhouettes in one pass) against one render per pose: the
    same start is kept and the polished pose is the same to the odd edge pixel."""
    scene, placer, back = placed_scene
    network = {"network": view_rotation(131, 12, -5)}
    out = {}
    for tiled in (True, False):
        p = placer(replace(DEFAULT_CONFIG, tiled_silhouettes=tiled))
        c, fit = p.place(back, network)
        out[tiled] = (c, p.polish((c, fit)))
    (c1, (pc1, f1)), (c0, (pc0, f0)) = out[True], out[False]
    assert c1.start == c0.start == "network" and c1.refined_iou == pytest.approx(c0.refined_iou, abs=1e-9)
    assert pc1.refined_iou == pytest.approx(pc0.refined_iou, abs=0.01) and pc1.refined_iou > 0.85
    assert geodesic_deg(f1.T_cam_from_canon[:3, :3], f0.T_cam_from_canon[:3, :3]) < 1.0


def test_the_answers_start_is_chosen_again_by_its_looks(placed_scene):
    """Placer.restart on a real render: an answer placed from the car's back (its outline nearly
    the front's) is moved to the true start, whose colour render looks more like the photo; the
    appearance alone (no network weight) decides the same, and with the option off nothing moves."""
    from workers.stages.rerank import APPEARANCE

    scene, placer, back = placed_scene
    network = {"network": view_rotation(131, 12, -5)}
    cfg = replace(DEFAULT_CONFIG, answer_start_appearance=2.0, answer_start_network_weight=0.0)
    p = placer(cfg)
    c, _ = p.place(back, network)
    assert c.start == "network"
    tried, fits, known = p._starts[back.cad_id]
    assert list(known) == ["network"] and known["network"][0] == c.refined_iou  # place()'s own render, reused
    wrong = (replace(c, start="feature"), fits["feature"])  # as if the silhouette had chosen the back
    scores = p.start_scores(back.cad_id)
    w = np.asarray(cfg.fused_weights)[-len(APPEARANCE):]
    assert w @ np.asarray(scores["network"][1]) > w @ np.asarray(scores["feature"][1]) + 1.0
    moved, fit = p.restart(wrong)
    assert moved.start == "network" and moved.lab == scores["network"][1].lab
    R_true = virtual_rotation(scene.T_cam_from_canon)
    assert geodesic_deg(virtual_rotation(fit.T_cam_from_canon), R_true) < 5.0
    off = placer(replace(cfg, answer_start_appearance=0.0))
    off.place(back, network)
    assert off.restart(wrong)[0].start == "feature"
