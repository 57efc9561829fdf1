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

    def placer(config=DEFAULT_CONFIG):
        return Placer(get_renderer(), cache, config, lambda _id: None, img, inst, scene.K)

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
