"""estimate() end to end: the round trip on a real render, and bad input -> SPEC error codes."""
import io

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


@pytest.mark.parametrize("name,a,e,i,seed", [("furniture-kit/chairDesk", 40, 20, 4, 1), ("car-kit/sedan", 215, 12, -5, 4)])
def test_round_trip(small_pipeline, names, name, a, e, i, seed):
    scene = render_scene(small_pipeline.catalog, names[name], a, e, i, seed=seed)
    est = small_pipeline.estimate_detailed(scene.jpeg(), EstimateOptions(intrinsics=_k(scene)))
    res = est.result
    assert res.intrinsics_source == "client" and res.intrinsics.fx == pytest.approx(700.0)
    assert len(res.objects) == 1
    obj = res.objects[0]
    assert obj.cad_id == names[name]
    # the pose is reported in the model frame: undo the (known) canonical transform to compare
    T_model = np.array(obj.pose)
    T_canon = T_model @ np.linalg.inv(est.objects[0].model.T_canon_from_model)
    assert geodesic_deg(T_canon[:3, :3], scene.T_cam_from_canon[:3, :3]) < 20
    assert obj.silhouette_iou > 0.7
    t_err = np.linalg.norm(T_canon[:3, 3] - scene.T_cam_from_canon[:3, 3]) / np.linalg.norm(scene.T_cam_from_canon[:3, 3])
    assert t_err < 0.1
    assert set(res.timings_ms) >= {"decode", "detect", "pose", "retrieve", "fit", "total"}
    assert obj.candidates[0].cad_id == obj.cad_id and obj.candidates[0].rank == 1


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
