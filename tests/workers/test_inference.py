"""workers/nets/inference.py and onnx_cpu.py: the CPU speed-ups keep every output of the shipped networks."""
from __future__ import annotations

import pytest
import torch
import torch.nn as nn

from workers.nets import onnx_cpu
from workers.nets.inference import ChannelsLast, fast_cpu
from workers.nets.onnx_cpu import OrtModule
from workers.stages.detect_net import NetDetector
from workers.stages.detect_net import default_weights as segnet_weights
from workers.stages.mask_refine_net import NetMaskRefiner
from workers.stages.pose_net import PoseNetStage
from workers.stages.pose_net import default_weights as posenet_weights


def _max_diff(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k] - b[k]).abs().max()) for k in a)


@pytest.mark.parametrize("runtime", ["torch", "onnxruntime"])
def test_shipped_networks_are_sped_up_with_the_same_outputs(runtime):
    from workers.nets.masknet import MaskNet, MaskNetConfig
    from workers.nets.posenet import PoseNet, PoseNetConfig
    from workers.nets.segnet import SegNet, SegNetConfig
    from workers.nets.weights import load_network
    from workers.stages.mask_refine_net import default_weights as masknet_weights

    g = torch.Generator().manual_seed(1)
    kind = OrtModule if runtime == "onnxruntime" else ChannelsLast
    det = NetDetector(segnet_weights(), device="cpu", runtime=runtime)
    assert isinstance(det.model, kind)
    if runtime == "torch":  # a folded copy: every BN was folded
        assert not any(isinstance(m, nn.BatchNorm2d) for m in det.model.inner.modules())
    original, _ = load_network(segnet_weights(), "segnet", SegNetConfig, SegNet, "cpu")
    for shape in [(1, 3, 224, 352), (2, 3, 384, 256)]:  # other shapes than the load-time check's
        x = torch.rand(*shape, generator=g) * 255
        with torch.inference_mode():
            assert _max_diff(original(x), det.model(x)) < 1e-3

    pose = PoseNetStage(posenet_weights(), device="cpu", runtime=runtime)
    assert isinstance(pose.model, kind)
    original, cfg = load_network(posenet_weights(), "posenet", PoseNetConfig, PoseNet, "cpu")
    x = torch.rand(3, 3, cfg.input_size, cfg.input_size, generator=g) * 255  # the batch the pipeline sends
    with torch.inference_mode():
        assert _max_diff(original(x), pose.model(x)) < 1e-3

    refiner = NetMaskRefiner(device="cpu", runtime=runtime)
    assert isinstance(refiner.model, kind)
    original, cfg = load_network(masknet_weights(), "masknet", MaskNetConfig, MaskNet, "cpu")
    x = torch.rand(2, 4, cfg.size, cfg.size, generator=g) * 255
    x[:, 3] = (x[:, 3] > 127).float()
    with torch.inference_mode():
        assert float((original(x) - refiner.model(x)).abs().max()) < 1e-3


def test_a_second_load_in_one_process_reuses_the_traced_graph(monkeypatch):
    NetMaskRefiner(device="cpu", runtime="onnxruntime")  # traced now or by an earlier test
    calls = []
    real = onnx_cpu._export
    monkeypatch.setattr(onnx_cpu, "_export", lambda *a: calls.append(1) or real(*a))
    assert isinstance(NetMaskRefiner(device="cpu", runtime="onnxruntime").model, OrtModule)
    assert calls == []


class _Odd(nn.Module):
    """A network whose 'fast' copy would differ: BN in train mode cannot be folded."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 4, 3)
        self.bn = nn.BatchNorm2d(4)

    def forward(self, x):
        return self.bn(self.conv(x))


class _Untraceable(_Odd):
    """The exporter has no ONNX operator for singular values; torch can fold it."""

    def forward(self, x):
        y = self.bn(self.conv(x))
        return y + torch.linalg.svdvals(y).sum() * 0


class _ShapeBaked(_Odd):
    """Python control flow on the input's size: a trace keeps the branch of the example's size."""

    def forward(self, x):
        y = self.bn(self.conv(x))
        return y * 2 if x.shape[-1] > 8 else y


@pytest.mark.parametrize("runtime", ["torch", "onnxruntime"])
def test_a_model_that_does_not_check_out_is_returned_unchanged(runtime):
    m = _Odd().train()
    assert fast_cpu(m, torch.rand(1, 3, 8, 8), runtime=runtime) is m  # training mode: left alone
    m.eval()
    m.bn.running_var.fill_(float("nan"))  # any copy gives other numbers than eval: refused
    assert fast_cpu(m, torch.rand(1, 3, 8, 8), runtime=runtime) is m
    good = _Odd().eval()
    fast = fast_cpu(good, torch.rand(1, 3, 8, 8), runtime=runtime, dynamic={0: "b", 2: "h", 3: "w"})
    assert isinstance(fast, OrtModule if runtime == "onnxruntime" else ChannelsLast)
    x = torch.rand(2, 3, 16, 16)
    with torch.no_grad():
        assert torch.allclose(good(x), fast(x), atol=1e-5)


def test_onnxruntime_falls_back_to_the_folded_torch_module():
    m = _Untraceable().eval()
    x = torch.rand(1, 3, 8, 8)
    assert onnx_cpu.ort_cpu(m, x) is None
    fast = fast_cpu(m, x, runtime="onnxruntime")
    assert isinstance(fast, ChannelsLast)
    with torch.no_grad():
        assert torch.allclose(m(x), fast(x), atol=1e-5)
    # right on the example, wrong at another size: caught by the second check, at a free axis's other size
    assert onnx_cpu.ort_cpu(_ShapeBaked().eval(), x, {0: "b", 2: "h", 3: "w"}) is None
    with pytest.raises(ValueError, match="runtime"):
        fast_cpu(m, x, runtime="tensorrt")


def test_an_unknown_runtime_setting_is_refused_at_start(monkeypatch):
    from pydantic import ValidationError

    from app.settings import Settings

    monkeypatch.setenv("CADPOSE_NET_RUNTIME", "torch")
    assert Settings().net_runtime == "torch"
    monkeypatch.setenv("CADPOSE_NET_RUNTIME", "tensorrt")
    with pytest.raises(ValidationError, match="net_runtime"):
        Settings()
