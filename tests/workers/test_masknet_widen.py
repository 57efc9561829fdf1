"""MaskNet widened (workers/nets/masknet_widen.py): the same outputs, then room to learn."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from workers.nets.masknet import MaskNet, MaskNetConfig, masknet_loss
from workers.nets.masknet_widen import widen
from workers.nets.weights import SHIPPED_DIR, load_network, save_checkpoint
from workers.training.train_mask_refiner import widen_start

V3 = SHIPPED_DIR / "masknet-v3.safetensors"


def _crops(n=3, size=128, seed=0):
    """RGB noise with a coarse mask channel of a disc: inputs the network's layers all respond to."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 4, size, size, generator=g) * 255
    yy, xx = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    x[:, 3] = (((yy - size / 2) ** 2 + (xx - size / 2) ** 2) < (size / 3) ** 2).float()
    return x


@pytest.mark.parametrize("width", [16, 24, 32])
def test_widened_shipped_masknet_gives_its_outputs_in_eval_and_training_mode(width):
    narrow, cfg = load_network(V3, "masknet", MaskNetConfig, MaskNet, "cpu")
    wide = widen(narrow, width)
    assert wide.config.width == width and wide.config.size == cfg.size
    n_narrow, n_wide = (sum(p.numel() for p in m.parameters()) for m in (narrow, wide))
    assert (n_wide > n_narrow) == (width > cfg.width)
    x = _crops()
    with torch.no_grad():
        a, b = narrow(x), wide(x)
    assert torch.allclose(a, b, atol=1e-4 * float(a.abs().max())), float((a - b).abs().max())
    # training mode: BatchNorm normalises by the batch; the old channels' statistics are the same
    narrow.train(), wide.train()
    with torch.no_grad():
        a, b = narrow(x), wide(x)
    assert torch.allclose(a, b, atol=1e-4 * float(a.abs().max()))


def test_widened_masknet_file_refines_a_real_render_as_the_shipped_one(small_settings, tmp_path):
    """The run-time path: a widened v3 saved to a file and loaded by NetMaskRefiner (ONNX Runtime
    where installed) gives the shipped v3's masks of a rendered car's coarse masks."""
    from cad_store.catalog import Catalog
    from tests.scenes import render_scene
    from workers.stages.mask_refine_net import NetMaskRefiner
    from workers.training.coarse_masks import simulate_coarse

    catalog = Catalog.from_settings(small_settings)
    cad = {m.name: m.cad_id for m in catalog.list()}["car-kit/sedan"]
    scene = render_scene(catalog, cad, 130, 10, -6, seed=1)
    coarse = [simulate_coarse(scene.mask, np.random.default_rng(k)) for k in range(3)]
    narrow, cfg = load_network(V3, "masknet", MaskNetConfig, MaskNet, "cpu")
    path = tmp_path / "masknet-wide.safetensors"
    save_checkpoint(path, widen(narrow, 24).state_dict(), {"kind": "masknet", "config": {**cfg.to_dict(), "width": 24}})
    shipped, wide = NetMaskRefiner(V3, device="cpu"), NetMaskRefiner(path, device="cpu")
    assert wide.config.width == 24
    for a, b in zip(shipped.refine_many(scene.rgb, coarse), wide.refine_many(scene.rgb, coarse)):
        assert a.any() and (a ^ b).sum() <= 2, int((a ^ b).sum())  # a pixel at 0.5 may round either way


def test_new_channels_get_gradients_and_start_to_feed_the_old_ones():
    """Zeroed weights from a new input to an old output move at the first steps: the widened net
    is not stuck at the narrow one."""
    torch.manual_seed(0)
    wide = widen(MaskNet(MaskNetConfig(size=32, width=8)), 12).train()
    x = _crops(4, 32)
    y = x[:, 3:].clone()
    pw = wide.up[0][3]  # up[0]'s pointwise conv: 8 -> 12 outputs from [y (16 -> 24) | skip (8 -> 12)]
    zeroed = pw.weight[:8, 16:24].detach().clone()  # old outputs <- the new y channels
    opt = torch.optim.SGD(wide.parameters(), lr=0.05)
    for _ in range(3):
        opt.zero_grad()
        masknet_loss(wide(x), y)["total"].backward()
        opt.step()
    assert float(zeroed.abs().max()) == 0.0 and float(pw.weight[:8, 16:24].abs().max()) > 0.0


def test_widen_start_loads_a_saved_narrow_checkpoint_and_refuses_other_configs(tmp_path):
    torch.manual_seed(1)
    narrow = MaskNet(MaskNetConfig(size=32, width=8)).eval()
    path = tmp_path / "narrow.safetensors"
    save_checkpoint(path, narrow.state_dict(), {"kind": "masknet", "config": narrow.config.to_dict(), "steps_done": 7})
    wide = MaskNet(MaskNetConfig(size=32, width=16))
    init = widen_start(wide, str(path))
    assert init["widened_from"] == 8 and init["steps_done"] == 7 and init["file"] == "narrow.safetensors"
    x = _crops(2, 32)
    with torch.no_grad():
        assert torch.allclose(narrow(x), wide.eval()(x), atol=1e-4)
    with pytest.raises(ValueError, match="differs in size"):
        widen_start(MaskNet(MaskNetConfig(size=64, width=16)), str(path))
    with pytest.raises(ValueError, match="cannot widen"):
        widen(narrow, 4)
