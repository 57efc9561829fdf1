"""The CLI on the small test catalog: catalog commands, estimate with overlay, error envelopes, training."""
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from app import cli
from app.settings import get_settings
from cad_store.catalog import Catalog
from tests.scenes import render_scene


@pytest.fixture
def use_data_dir(monkeypatch):
    def _use(path):
        monkeypatch.setenv("CADPOSE_DATA_DIR", str(path))
        get_settings.cache_clear()

    yield _use
    get_settings.cache_clear()


def test_catalog_add_list_and_errors(tmp_path, use_data_dir, capsys):
    use_data_dir(tmp_path / "data")
    box = tmp_path / "crate.obj"
    box.write_text(trimesh.creation.box(extents=(40, 30, 20)).export(file_type="obj"))
    assert cli.main(["catalog", "add", str(box), "--category", "crate", "--units", "cm"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["extents"] == pytest.approx([0.4, 0.3, 0.2]) and info["status"] == "pending"
    assert cli.main(["catalog", "list"]) == 0
    assert info["cad_id"] in capsys.readouterr().out
    bad = tmp_path / "broken.obj"
    bad.write_text("v 0 0 0\nf 1 2 3\ngarbage")
    assert cli.main(["catalog", "add", str(bad), "--category", "crate"]) == 2
    assert json.loads(capsys.readouterr().out)["error"]["code"] == "mesh_invalid"


def test_estimate_prints_result_and_writes_overlay(small_settings, tmp_path, use_data_dir, capsys):
    use_data_dir(small_settings.data_dir)
    catalog = Catalog.from_settings(small_settings)
    cad_id = {m.name: m.cad_id for m in catalog.list()}["car-kit/van"]
    scene = render_scene(catalog, cad_id, 300, 15, 0, seed=5)
    photo = tmp_path / "van.jpg"
    photo.write_bytes(scene.jpeg())
    overlay = tmp_path / "overlay.png"
    K = scene.K
    ys, xs = scene.mask.nonzero()  # the client-detected box path (SPEC bbox)
    box = f"{xs.min() - 4},{ys.min() - 4},{xs.max() + 4},{ys.max() + 4}"
    code = cli.main(["estimate", str(photo), "--quiet", "--overlay", str(overlay), "--bbox", box,
                     "--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["objects"][0]["cad_id"] == cad_id
    assert overlay.stat().st_size > 10_000


def test_estimate_bad_photo_prints_error_envelope(small_settings, tmp_path, use_data_dir, capsys):
    use_data_dir(small_settings.data_dir)
    photo = tmp_path / "notes.jpg"
    photo.write_text("not a photo")
    assert cli.main(["estimate", str(photo), "--quiet"]) == 2
    assert json.loads(capsys.readouterr().out)["error"]["code"] == "unsupported_media_type"


def test_train_detector_writes_weights_and_loss_curves(small_settings, tmp_path, use_data_dir, capsys):
    """A two-step run through the CLI (CenterNet's focal loss for the centres): weights that load,
    the loss in their metadata, and the loss curves as a picture; then fine-tunes from it (a
    contact head, another input size, a teacher) and a larger backbone grown from it."""
    import cv2

    from workers.nets.weights import load_checkpoint
    from workers.stages.detect_net import NetDetector

    use_data_dir(small_settings.data_dir)
    out = tmp_path / "segnet.safetensors"
    assert cli.main(["train", "detector", "--steps", "2", "--batch", "2", "--sprites-per-model", "2",
                     "--loader-workers", "0", "--threads", "1", "--width", "32", "--center-loss", "focal",
                     "--out", str(out)]) == 0
    assert "loss curves to" in capsys.readouterr().out
    assert load_checkpoint(out)[1]["loss"] == {"semantic": 1.0, "dice": 1.0, "center": 1.0, "offset": 1.0,
                                               "center_loss": "focal", "boundary": 1.0, "distill": 0.0,
                                               "mimic": 0.0, "task": True}
    from workers.nets.weights import resolve_device
    assert load_checkpoint(out)[1]["train"]["device"] == str(resolve_device("auto"))  # --device auto: what it ran on
    png = cv2.imread(str(out.with_suffix(".loss.png")))
    assert png is not None and png.shape[0] > 100 and png.std() > 5
    NetDetector(out).detect(np.zeros((96, 128, 3), np.uint8))

    # on from it with a fresh contact head, held to it as the teacher of its categories
    more = tmp_path / "segnet-contacts.safetensors"
    assert cli.main(["train", "detector", "--steps", "1", "--batch", "2", "--sprites-per-model", "2",
                     "--loader-workers", "0", "--threads", "1", "--width", "32", "--boundary", "--init", str(out), "--autocast", "on",
                     "--input-long-side", "160", "--scene", "width=160", "height=120",
                     "--distill", str(out), "--rendered-scenes", "2", "--rendered-multi", "2", "--rendered-multi-weight", "3",
                     "--out", str(more)]) == 0
    with pytest.raises(SystemExit, match="the size the network will run at"):
        cli.main(["train", "detector", "--steps", "1", "--input-long-side", "512", "--out", str(tmp_path / "x.safetensors")])
    with pytest.raises(SystemExit, match="needs --rendered-scenes and --rendered-multi"):
        cli.main(["train", "detector", "--steps", "1", "--rendered-multi-weight", "3", "--out", str(tmp_path / "x.safetensors")])
    meta = load_checkpoint(more)[1]
    banks = [Path(d).name for d in meta["scene"]["rendered_dirs"]]
    assert banks == ["rendered-scenes"] + ["rendered-multi"] * 3  # drawn 3x as often
    assert meta["config"]["boundary"] and meta["init"]["reinit"] == ["boundary_head."]
    assert meta["distill"] == out.name and meta["loss"]["distill"] == 1.0
    assert meta["train"]["autocast"] is True  # --autocast on: bfloat16 on whatever device it ran on
    assert meta["config"]["input_long_side"] == 160  # a fine-tune at another size keeps the weights, runs at its own
    from workers.nets.segnet_codec import DecodeParams

    cuts = NetDetector(more, params=DecodeParams(vote_radius=4.0, cut_threshold=0.5))
    assert "+cuts(t0.5" in cuts.version and cuts.config.input_long_side == 160
    cuts.detect(np.zeros((96, 128, 3), np.uint8), max_objects=3)

    # a larger backbone grown from it: its decoder and heads, the laterals regressed on its own
    grown = tmp_path / "segnet-large.safetensors"
    assert cli.main(["train", "detector", "--steps", "1", "--batch", "2", "--sprites-per-model", "2",
                     "--loader-workers", "0", "--threads", "1", "--width", "32", "--boundary",
                     "--backbone", "mobilenet_v3_large", "--grow-from", str(more), "--mimic-only",
                     "--train-only", "backbone", "lateral", "--out", str(grown)]) == 0
    meta = load_checkpoint(grown)[1]
    assert meta["config"]["backbone"] == "mobilenet_v3_large" and meta["init"]["grown_from"] == "mobilenet_v3_small"
    assert meta["loss"]["mimic"] == 1.0 and not meta["loss"]["task"] and meta["train_only"] == ["backbone", "lateral"]
    NetDetector(grown).detect(np.zeros((96, 128, 3), np.uint8), max_objects=3)
    with pytest.raises(SystemExit, match="without --init or --distill"):
        cli.main(["train", "detector", "--steps", "1", "--backbone", "mobilenet_v3_large", "--grow-from", str(more),
                  "--distill", str(out), "--out", str(tmp_path / "y.safetensors")])


def test_train_mask_refiner_on_both_banks_and_bench_masks_of_several_objects(small_settings, tmp_path, use_data_dir,
                                                                              capsys):
    """MaskNet trained on the single- and the multi-object bank (the latter with the several-object
    path's masks), then every refiner measured on a multi-object set's matched objects."""
    from workers.nets.weights import load_checkpoint

    use_data_dir(small_settings.data_dir)
    out = tmp_path / "masknet.safetensors"
    assert cli.main(["train", "mask-refiner", "--steps", "1", "--batch", "2", "--sprites-per-model", "2",
                     "--loader-workers", "0", "--threads", "1", "--width", "8", "--size", "64",
                     "--rendered-scenes", "2", "--rendered-multi", "2", "--out", str(out)]) == 0
    data = load_checkpoint(out)[1]["data"]
    assert Path(data["rendered_dir"]).name == "rendered-scenes" and Path(data["rendered_multi_dir"]).name == "rendered-multi"
    assert list((Path(data["rendered_multi_dir"]) / "coarse").glob("*_*.png"))  # one mask per object found
    with pytest.raises(SystemExit, match="needs --rendered-scenes"):
        cli.main(["train", "mask-refiner", "--steps", "1", "--rendered-multi", "2", "--out", str(tmp_path / "x.safetensors")])
    with pytest.raises(SystemExit, match="not both"):  # refused before any bank is built
        cli.main(["train", "mask-refiner", "--steps", "1", "--widen-from", str(out), "--init", str(out), "--width", "12",
                  "--out", str(tmp_path / "x.safetensors")])
    capsys.readouterr()
    multi = tmp_path / "multi"
    assert cli.main(["bench", "make-multi", "--n", "3", "--seed", "4", "--out", str(multi)]) == 0
    assert cli.main(["bench", "masks", "--several", "--set", str(multi), "--weights", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "+several(" in printed and "| union + edges |" in printed
    found = int(printed.split(" detections matched")[0].rsplit(", ", 1)[1])
    assert found >= 3  # several objects of three photos


def test_eval_pose_and_bench_pose_take_the_same_options():
    from app.cli import build_parser

    p = build_parser()
    for argv in (["eval-pose"], ["bench", "pose"]):
        a = p.parse_args(argv + ["--mirror", "--weights", "a.safetensors", "b.safetensors", "--limit", "5"])
        assert (a.action, a.mirror, a.weights, a.limit) == ("pose", True, ["a.safetensors", "b.safetensors"], 5)


def test_bench_detect_asks_for_the_objects_it_is_told(small_settings, tmp_path, use_data_dir, capsys):
    """A multi-object set is detected for as many objects as its photos hold unless
    --max-objects says otherwise; a one-object set asked for 3 is how a several-object request's
    false extras are counted (docs/BENCHMARKS.md, "SegNet v15b")."""
    use_data_dir(small_settings.data_dir)
    multi = tmp_path / "multi"
    assert cli.main(["bench", "make-multi", "--n", "3", "--seed", "4", "--out", str(multi)]) == 0
    capsys.readouterr()
    reports = {}
    for k in (None, 1):
        argv = ["bench", "detect", "--set", str(multi), "--no-hint"] + (["--max-objects", str(k)] if k else [])
        assert cli.main(argv) == 0
        out = capsys.readouterr().out
        reports[k] = json.loads(out[out.index("{"):out.rindex("}") + 1])
    assert reports[None]["max_objects"] >= 2 and reports[1]["max_objects"] == 1  # these 3 photos hold 2 objects at most
    assert reports[1]["predictions"] <= reports[1]["images"] < reports[None]["predictions"]
    with pytest.raises(SystemExit):
        cli.main(["bench", "detect", "--set", str(multi), "--max-objects", "0"])


def test_max_objects_is_bounded_as_the_api_bounds_it(capsys):
    """estimate, bench detect and bench multi take --max-objects within EstimateOptions' 1..10:
    0 or 11 is a usage error (argparse's exit 2), not a pydantic traceback after the models load."""
    p = cli.build_parser()
    for argv in (["estimate", "photo.jpg"], ["bench", "detect"], ["bench", "multi"]):
        assert p.parse_args(argv + ["--max-objects", "10"]).max_objects == 10
        for bad in ("0", "11", "two"):
            with pytest.raises(SystemExit) as exit_:
                p.parse_args(argv + ["--max-objects", bad])
            assert exit_.value.code == 2
    assert "greater than or equal to 1" in capsys.readouterr().err
