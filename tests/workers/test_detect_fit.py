"""Refitting the detector's ranker and score calibration (workers/bench/detect_fit.py) on a tiny set."""
from __future__ import annotations

import math

import cv2
import pytest

from workers.bench.detect_eval import box_iou
from workers.bench.detect_fit import fit_detector, format_weights
from workers.bench.make import load_test_set, make_test_set
from workers.stages.detect_classical import DEFAULT_CONFIG, DetectConfig, proposal_maps, ranked_candidates

SEED, N = 7, 12


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """(test-set dir, refitted DetectConfig, report) for 12 seeded chair / car images."""
    from cad_store.catalog import Catalog
    from cad_store.default_catalog import seed

    root = tmp_path_factory.mktemp("detect-fit")
    catalog = Catalog(root / "catalog.sqlite", root / "meshes")
    seed(catalog, {"chair", "car"})
    out = make_test_set(catalog, root / "set", N, SEED, progress=False)
    cfg, report = fit_detector(out, progress=False, n_empty=4)
    return out, cfg, report


def test_fitted_config_is_valid_and_finite(fitted):
    _, cfg, report = fitted
    assert isinstance(cfg, DetectConfig)
    assert [n for n, *_ in cfg.rank_weights] == [n for n, *_ in DEFAULT_CONFIG.rank_weights]
    for _, mu, sd, w in cfg.rank_weights:
        assert math.isfinite(mu) and math.isfinite(w) and math.isfinite(sd) and sd > 0
    assert all(math.isfinite(v) for v in (cfg.rank_bias, cfg.score_a, cfg.score_b, cfg.score_c))
    assert cfg.rank_weights != DEFAULT_CONFIG.rank_weights  # really refitted, not copied
    assert cfg.grabcut_side == DEFAULT_CONFIG.grabcut_side  # the other fields are kept
    assert report["images"] == N and report["candidates"] > N and report["rank_images_used"] > 0
    src = format_weights(cfg)
    assert src.count('("') == len(cfg.rank_weights) and "score_c: float =" in src


def test_ranker_puts_the_object_in_the_top_3(fitted):
    out, cfg, _ = fitted
    hits = reachable = total = 0  # reachable: some candidate box overlaps the GT box at all
    for r in load_test_set(out):
        if not r["objects"]:
            continue
        p = proposal_maps(cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB), cfg)
        gt = r["objects"][0]["bbox"]
        ious = [box_iou(tuple(v / p.scale - 0.5 for v in b), gt) for _, b in ranked_candidates(p, cfg)]
        total += 1
        reachable += max(ious, default=0.0) > 0.5
        hits += max(ious[:3], default=0.0) > 0.5
    assert total >= 8 and reachable >= total / 2, (reachable, total)
    assert hits >= 0.75 * reachable, (hits, reachable, total)  # on the set it was fitted on (8 of 9 here)
