"""The shared training loop's device handling (workers/training/loop.py): a GPU run is the same
code as a CPU run with the batch moved and the forward pass under bfloat16 autocast, so the
autocast path is exercised here on the CPU."""
import json
from functools import partial

import numpy as np
import pytest
import torch

from workers.nets.segnet import SegNet, SegNetConfig, SegNetLossWeights
from workers.nets.segnet_codec import encode
from workers.nets.weights import load_checkpoint, resolve_device
from workers.training.loop import TrainParams, to_device, train
from workers.training.train_detector import _loss


def _one_scene(h=96, w=128):
    inst = np.zeros((h, w), np.int32)
    inst[20:70, 10:60] = 1
    inst[30:80, 70:120] = 2
    image = torch.zeros(3, h, w)
    image[:, 20:70, 10:60] = 200.0
    image[:, 30:80, 70:120] = 90.0
    return image, {k: torch.from_numpy(v) for k, v in encode(inst, inst.astype(np.uint8)).items()}


def _losses(path):
    return [json.loads(line)["total"] for line in path.with_suffix(".log.jsonl").read_text().splitlines()]


def test_a_run_learns_and_saves_float32_weights_on_the_cpu(tmp_path):
    """Twelve steps on one repeated scene, under bfloat16 autocast and without (a CPU's default),
    from the same start: each loss falls, autocast's first loss is the fp32 one up to bfloat16's
    rounding (so autocast was on, and only rounds), the weights come out float32 on the CPU and
    load into a fresh network, and the metadata says what the run ran on."""
    first = {}
    for autocast in (True, None):
        torch.manual_seed(0)
        net = SegNet(SegNetConfig(categories=("a", "b"), width=16))
        params = TrainParams(steps=12, batch=2, lr=2e-2, warmup=0, workers=0, device="cpu", autocast=autocast)
        out = train(net, partial(_loss, weights=SegNetLossWeights()), [_one_scene()] * 24, params,
                    tmp_path / f"s{autocast}.safetensors", {}, progress=False)
        losses = _losses(out)
        assert len(losses) == 12 and all(np.isfinite(losses))
        assert np.mean(losses[-3:]) < 0.8 * np.mean(losses[:3]), losses
        first[autocast] = losses[0]
        sd, meta = load_checkpoint(out)
        assert all(v.dtype in (torch.float32, torch.int64) and v.device.type == "cpu" for v in sd.values())
        assert meta["train"]["device"] == "cpu" and meta["train"]["autocast"] is bool(autocast)
        SegNet(SegNetConfig(categories=("a", "b"), width=16)).load_state_dict(sd)
    assert first[True] != first[None] and first[True] == pytest.approx(first[None], rel=0.05)


def test_device_names_and_batches_on_a_device(tmp_path):
    """auto is the CPU where torch sees no GPU; a GPU torch cannot see, or a device it cannot
    train on, is refused by name; a batch keeps its structure on its way to the device."""
    if not torch.cuda.is_available():
        assert resolve_device("auto") == torch.device("cpu")
        with pytest.raises(ValueError, match="no CUDA GPU"):
            resolve_device("cuda")
        with pytest.raises(ValueError, match="no CUDA GPU"):
            train(torch.nn.Linear(1, 1), None, [], TrainParams(device="cuda"), tmp_path / "x.safetensors", {})
    for bad in ("tpu", "gpu", "meta"):
        with pytest.raises(ValueError, match="'cpu', 'cuda' or 'auto'"):
            resolve_device(bad)
    image, target = _one_scene()
    moved = to_device((image, target, 3), torch.device("cpu"))
    assert isinstance(moved, tuple) and moved[2] == 3 and set(moved[1]) == set(target)
    assert torch.equal(moved[0], image) and all(torch.equal(moved[1][k], target[k]) for k in target)


def test_cpu_autocast_warns_where_bfloat16_is_emulated(tmp_path, monkeypatch):
    """--autocast on a CPU without native bfloat16 (AVX512-BF16 / AMX) runs, with a warning that
    says it is slower than float32; with native bfloat16, or without autocast, no warning."""
    import warnings

    import workers.training.loop as loop

    def run(name, autocast):
        torch.manual_seed(0)
        net = SegNet(SegNetConfig(categories=("a", "b"), width=16))
        params = TrainParams(steps=1, batch=2, warmup=0, workers=0, device="cpu", autocast=autocast)
        train(net, partial(_loss, weights=SegNetLossWeights()), [_one_scene()] * 2, params,
              tmp_path / f"{name}.safetensors", {}, progress=False)

    assert isinstance(loop.cpu_has_native_bf16(), bool)  # this machine's answer, whatever it is
    monkeypatch.setattr(loop, "cpu_has_native_bf16", lambda: False)
    with pytest.warns(UserWarning, match="emulated"):
        run("emulated", True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        run("fp32", False)
        monkeypatch.setattr(loop, "cpu_has_native_bf16", lambda: True)
        run("native", True)
