"""The identity cue (workers/stages/identify.py): the discriminant by hand, and on real renders."""
import math

import numpy as np
import pytest

from workers.stages.identify import LOG_P_FLOOR, Identifier, IdentityParams, IdentityStage, model_crops


def test_discriminant_by_hand():
    # one feature; model a at 0 and 2, model b at 4 and 6: mean 3, std sqrt(5), standardised
    # within-model variance 1/5 and between-model variance 4/5, so Fisher's direction (v' S v = 1)
    # is sqrt(5) and z = x - 3: a's crops at -3 and -1, b's at 1 and 3
    ident = Identifier.fit({"a": np.array([[0.0], [2.0]]), "b": np.array([[4.0], [6.0]])}, ridge=0.0, bandwidth=2.0)
    assert sorted(abs(ident.points.ravel())) == pytest.approx([1, 1, 3, 3], abs=1e-5)
    lp = ident.log_probs(np.array([3.0]))  # half way: even odds
    assert lp["a"] == pytest.approx(math.log(0.5)) and lp["b"] == pytest.approx(math.log(0.5))
    # x = 4, z = 1: densities mean(exp(-16/4), exp(-4/4)) for a, mean(exp(0), exp(-4/4)) for b
    da, db = (math.exp(-4) + math.exp(-1)) / 2, (1 + math.exp(-1)) / 2
    lp = ident.log_probs(np.array([4.0]))
    assert lp["a"] == pytest.approx(math.log(da / (da + db)), abs=1e-6)
    assert lp["b"] == pytest.approx(math.log(db / (da + db)), abs=1e-6)


def test_discriminant_separates_clusters_and_needs_two_models():
    rng = np.random.default_rng(0)
    centres = rng.normal(0, 1, (5, 30))
    emb = {f"m{k}": c + rng.normal(0, 0.7, (40, 30)) for k, c in enumerate(centres)}
    ident = Identifier.fit(emb)
    hits = [max(lp := ident.log_probs(c + rng.normal(0, 0.7, 30)), key=lp.get) == f"m{k}"
            for k, c in enumerate(centres) for _ in range(10)]
    assert np.mean(hits) > 0.9
    assert sum(math.exp(v) for v in ident.log_probs(centres[0]).values()) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        Identifier.fit({"m0": emb["m0"]})


def test_identity_on_real_renders(small_pipeline):
    """New renders of the small catalog's models (other viewpoints, lights and jitter than
    the bank's), embedded as the pipeline embeds a detection, are identified."""
    stage = small_pipeline.identity
    assert stage is not None and stage.identifier is not None
    assert sorted(stage.identifier.cad_ids) == sorted(small_pipeline.cache.models)
    params = IdentityParams(sprites=4, crops_per_sprite=1, seed=99)
    hits = []
    for cad_id, mv in small_pipeline.cache.models.items():
        small_pipeline.ensure_render_model(cad_id)
        crops = model_crops(cad_id, mv.category, mv.hull, params, small_pipeline.pose_net.config.input_size)
        assert crops.shape[1:] == (small_pipeline.pose_net.config.input_size,) * 2 + (3,)
        for e in small_pipeline.pose_net.embed(crops):  # mirror-averaged, as predict(mask=...) embeds a detection
            lp = stage.identifier.log_probs(e)
            hits.append(max(lp, key=lp.get) == cad_id)
    assert np.mean(hits) >= 0.75, hits


def test_bank_is_reused_and_unknown_candidates_get_no_cue(small_pipeline, monkeypatch):
    stage = small_pipeline.identity
    ids = sorted(small_pipeline.cache.models)
    files = sorted(p.name for p in stage.bank.dir.glob("*.npy"))
    assert len(files) == len(ids)
    # a second stage on the same cache directory loads the bank: nothing is rendered again
    monkeypatch.setattr("workers.stages.identify.model_crops", lambda *a, **k: pytest.fail("re-embedded"))
    again = IdentityStage(small_pipeline.settings.cache_dir, small_pipeline.pose_net, small_pipeline.ensure_render_model)
    again.refresh(small_pipeline.cache.models, progress=False)
    e = np.load(stage.bank.path(small_pipeline.cache.models[ids[0]].path.stem)).astype(np.float32).mean(0)
    assert again.log_probs(e, ids) == stage.log_probs(e, ids)
    lp = stage.log_probs(e, ids)
    assert set(lp) == set(ids) and min(lp.values()) >= LOG_P_FLOOR and max(lp, key=lp.get) == ids[0]
    assert stage.log_probs(e, ids + ["cad_not_in_the_bank"]) == {}
    assert stage.log_probs(None, ids) == {}


def test_a_detection_is_embedded_as_the_bank_is(small_pipeline):
    from cad_store.views import bbox_crop
    from workers.stages.pose_net import MASK_FILL, masked_crop

    rng = np.random.default_rng(0)
    rgb = (rng.random((300, 400, 3)) * 255).astype(np.uint8)
    mask = np.zeros((300, 400), bool)
    mask[80:260, 70:230] = True
    box = (70.0, 80.0, 230.0, 260.0)
    net = small_pipeline.pose_net
    n = net.config.input_size
    prior = net.predict(rgb, box, mask=mask)
    crop_mask = bbox_crop(mask.astype(np.uint8) * 255, box, n) > 127
    masked = masked_crop(bbox_crop(rgb, box, n), crop_mask)
    assert (masked[~crop_mask] == MASK_FILL).all() and crop_mask.mean() > 0.3
    np.testing.assert_allclose(prior.embedding, net.embed(masked[None])[0], atol=1e-4)
    np.testing.assert_allclose(prior.embedding, net.embed_detection(rgb, box, mask), atol=1e-4)
    plain = net.predict(rgb, box)
    assert plain.embedding is None  # no mask: no identity rows run
    assert plain.angles == pytest.approx(prior.angles, abs=1e-3)  # the rotation is the unmasked crop's


def test_a_model_that_becomes_ready_later_joins(small_pipeline, monkeypatch, tmp_path):
    """Only the new model is embedded; the discriminant is refitted over all of them."""
    import shutil

    import workers.stages.identify as identify

    models = small_pipeline.cache.models
    ids = sorted(models)
    stage = IdentityStage(tmp_path, small_pipeline.pose_net, small_pipeline.ensure_render_model)
    stage.bank.dir.mkdir(parents=True)
    for cad_id in ids[:-1]:  # the bank already holds every model but the last
        key = models[cad_id].path.stem
        shutil.copy(small_pipeline.identity.bank.path(key), stage.bank.path(key))
    embedded = []
    real = identify.model_crops
    monkeypatch.setattr(identify, "model_crops", lambda cad_id, *a, **k: embedded.append(cad_id) or real(cad_id, *a, **k))
    stage.refresh({c: models[c] for c in ids[:-1]}, progress=False)
    assert embedded == [] and sorted(stage.identifier.cad_ids) == ids[:-1]
    stage.refresh(models, progress=False)
    assert embedded == [ids[-1]] and sorted(stage.identifier.cad_ids) == ids
    assert stage.bank.path(models[ids[-1]].path.stem).is_file()


def test_bench_identity_on_a_rendered_set(small_pipeline, tmp_path):
    from workers.bench.identity_eval import evaluate_identity, identity_table
    from workers.bench.make import make_test_set

    set_dir = make_test_set(small_pipeline.catalog, tmp_path / "set", 8, 5, progress=False)
    res = evaluate_identity(set_dir, small_pipeline)
    n = len(res["gt"])
    assert n >= 6 and len(res["detected"]) == n and len(res["category"]) == n
    # six models, true boxes and masks of real renders: nearly all named right, categories all
    assert np.mean([r["top1"] for r in res["gt"]]) >= 0.65 and all(r["top5"] for r in res["gt"])
    assert np.mean([r["category"] for r in res["gt"]]) >= 0.85
    table = identity_table(res, len(small_pipeline.identity.identifier.cad_ids))
    assert "| ground-truth box and mask |" in table and "| chair |" in table


def test_category_probs_sum_each_categorys_models(small_pipeline):
    """The identity cue's category belief: its models' probabilities summed per category."""
    stage = small_pipeline.identity
    models = small_pipeline.cache.models
    category_of = {c: m.category for c, m in models.items()}
    cad_id = sorted(models)[0]
    e = np.load(stage.bank.path(models[cad_id].path.stem)).astype(np.float32).mean(0)
    per_cat = stage.category_probs(e, category_of)
    lp = stage.identifier.log_probs(e)
    assert set(per_cat) == set(category_of.values()) and sum(per_cat.values()) == pytest.approx(1.0)
    for cat, p in per_cat.items():
        assert p == pytest.approx(sum(math.exp(v) for c, v in lp.items() if category_of[c] == cat))
    assert max(per_cat, key=per_cat.get) == category_of[cad_id]
    assert stage.category_probs(None, category_of) == {}
