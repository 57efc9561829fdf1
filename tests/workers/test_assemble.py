"""COCO RLE masks (cross-checked with pycocotools) and the pose composition of assemble."""
import numpy as np
import pytest

from app.schemas import Scorer
from cad_store.frames import make_transform, rot_x, view_rotation
from workers.stages.assemble import assemble_object, encode_mask, rle_counts
from workers.stages.retrieve import CandidateScore

mask_api = pytest.importorskip("pycocotools.mask")


def test_rle_counts_hand_value():
    # 2x3, column-major flattening: col0 = [0, 1], col1 = [1, 1], col2 = [0, 0] -> 0 1 1 1 0 0
    m = np.array([[0, 1, 0], [1, 1, 0]], bool)
    assert rle_counts(m) == [1, 3, 2]
    assert rle_counts(np.ones((2, 2), bool)) == [0, 4]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rle_matches_pycocotools(seed):
    rng = np.random.default_rng(seed)
    m = np.zeros((97, 131), np.uint8)
    m[rng.integers(0, 50):rng.integers(50, 97), rng.integers(0, 60):rng.integers(60, 131)] = 1
    m[rng.random(m.shape) < 0.05] ^= 1
    ref = mask_api.encode(np.asfortranarray(m))
    assert encode_mask(m.astype(bool)) == ref["counts"].decode()
    back = mask_api.decode({"size": [97, 131], "counts": encode_mask(m.astype(bool))})
    assert np.array_equal(back, m)


def test_assemble_composes_model_frame_and_opengl():
    T_cam_from_canon = make_transform(view_rotation(30, 10, 0), [0.1, -0.2, 3.0])
    T_canon_from_model = make_transform(rot_x(90), [0.0, 0.0, -0.4])
    best = CandidateScore("cad_a", "chair", "a", 5, 0.0, 12, 0.9, 10.8, None)
    obj = assemble_object(best, [best], Scorer.sm_at, T_cam_from_canon, T_canon_from_model, (37.5, 7.5, 0.0),
                          (10, 20, 110, 220), np.ones((300, 200), bool), 10.8, 0.8, 0.8)
    T = np.array(obj.pose)
    assert np.allclose(T, T_cam_from_canon @ T_canon_from_model, atol=1e-5)
    assert np.allclose(np.array(obj.pose_opengl), np.diag([1, -1, -1, 1]) @ T, atol=1e-5)
    w, x, y, z = obj.quaternion
    assert w >= 0 and np.isclose(w * w + x * x + y * y + z * z, 1, atol=1e-5)
    assert obj.candidates[0].rank == 1 and obj.mask_size == [300, 200]
