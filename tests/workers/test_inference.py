"""workers/nets/inference.py: the CPU speed-ups keep every output of the shipped networks."""
from __future__ import annotations

import torch
import torch.nn as nn

from workers.nets.inference import ChannelsLast, fast_cpu
from workers.stages.detect_net import NetDetector
from workers.stages.detect_net import default_weights as segnet_weights
from workers.stages.pose_net import PoseNetStage
from workers.stages.pose_net import default_weights as posenet_weights


def _max_diff(a: dict, b: dict) -> float:
    return max(float((a[k] - b[k]).abs().max()) for k in a)


def test_shipped_networks_are_sped_up_with_the_same_outputs():
    g = torch.Generator().manual_seed(1)
    det = NetDetector(segnet_weights(), device="cpu")
    assert isinstance(det.model, ChannelsLast)
    plain = det.model.inner  # a folded copy; rebuild the original to compare against
    from workers.nets.segnet import SegNet, SegNetConfig
    from workers.nets.weights import load_network

    original, _ = load_network(segnet_weights(), "segnet", SegNetConfig, SegNet, "cpu")
    x = torch.rand(1, 3, 224, 352, generator=g) * 255  # another shape than the load-time check's
    with torch.inference_mode():
        assert _max_diff(original(x), det.model(x)) < 1e-3
    assert not any(isinstance(m, nn.BatchNorm2d) for m in plain.modules())  # every BN was folded

    pose = PoseNetStage(posenet_weights(), device="cpu")
    from workers.nets.posenet import PoseNet, PoseNetConfig

    original, cfg = load_network(posenet_weights(), "posenet", PoseNetConfig, PoseNet, "cpu")
    x = torch.rand(2, 3, cfg.input_size, cfg.input_size, generator=g) * 255
    with torch.inference_mode():
        assert _max_diff(original(x), pose.model(x)) < 1e-3


class _Odd(nn.Module):
    """A network whose 'fast' copy would differ: BN in train mode cannot be folded."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 4, 3)
        self.bn = nn.BatchNorm2d(4)

    def forward(self, x):
        return self.bn(self.conv(x))


def test_a_model_that_does_not_check_out_is_returned_unchanged():
    m = _Odd().train()
    assert fast_cpu(m, torch.rand(1, 3, 8, 8)) is m  # training mode: left alone
    m.eval()
    m.bn.running_var.fill_(float("nan"))  # folding would give other numbers than eval: refused
    assert fast_cpu(m, torch.rand(1, 3, 8, 8)) is m
    good = _Odd().eval()
    fast = fast_cpu(good, torch.rand(1, 3, 8, 8))
    assert isinstance(fast, ChannelsLast)
    x = torch.rand(2, 3, 16, 16)
    with torch.no_grad():
        assert torch.allclose(good(x), fast(x), atol=1e-5)
