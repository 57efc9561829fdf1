"""`cadpose bench train-step`: seconds per training step of SegNet and PoseNet in float32 and under
bfloat16 autocast, on this machine's device, with the real losses and the optimiser step.
Synthetic inputs: this measures the network, not the data pipeline (the training log's wall_s
holds that). It decides `cadpose train ... --autocast on` on a CPU: CPUs with AVX512-BF16 or AMX
run bfloat16 convolutions faster than float32 ones; CPUs without them may run them slower.
Prints one JSON line per network and precision.
"""
from __future__ import annotations

import json
import time

import numpy as np
import torch

from workers.bench.gpu_pose import pose_training_case
from workers.nets.segnet import SegNet, SegNetConfig, SegNetLossWeights, segnet_loss
from workers.nets.segnet_codec import encode
from workers.nets.weights import resolve_device

# (network, backbone, input width, height, batch): the shipped training sizes
CONFIGS = (("segnet", "mobilenet_v3_small", 384, 288, 16), ("segnet", "mobilenet_v3_large", 384, 288, 16),
           ("posenet", "mobilenet_v3_small", 192, 192, 32))


def _segnet_case(backbone: str, w: int, h: int, batch: int, dev: torch.device):
    model = SegNet(SegNetConfig(categories=tuple("abcdefghij"), backbone=backbone, boundary=True))
    inst = np.zeros((h, w), np.int32)  # two touching boxes, so every loss term (contacts included) is live
    inst[h // 4: 3 * h // 4, w // 8: w // 2] = 1
    inst[h // 3: 5 * h // 6, w // 2: 7 * w // 8] = 2
    target = {k: torch.from_numpy(np.stack([v] * batch)).to(dev) for k, v in encode(inst, np.clip(inst, 0, 2).astype(np.uint8)).items()}
    weights = SegNetLossWeights(center_loss="focal")
    x = torch.rand((batch, 3, h, w), device=dev) * 255
    return model.to(dev), x, lambda out: segnet_loss(out, target, weights)["total"]


def measure(net: str, backbone: str, w: int, h: int, batch: int, autocast: bool, device: str = "cpu",
            iters: int = 4, warmup: int = 2) -> dict:
    """Median seconds of one training step (forward, loss, backward, AdamW step) after warm-ups."""
    dev = resolve_device(device)
    torch.manual_seed(0)
    model, x, loss_of = (_segnet_case(backbone, w, h, batch, dev) if net == "segnet"
                         else pose_training_case(backbone, w, batch, dev))  # PoseNet as `cadpose bench gpu` trains it
    model.train()
    opt = torch.optim.AdamW(model.parameters(), 1e-4)
    times, losses = [], []
    for i in range(warmup + iters):
        t = time.perf_counter()
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=autocast):
            loss = loss_of(model(x))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if dev.type == "cuda":
            torch.cuda.synchronize()
        losses.append(float(loss.detach()))
        if i >= warmup:
            times.append(time.perf_counter() - t)
    s = float(np.median(times))
    return {"net": net, "backbone": backbone, "input": f"{w}x{h}", "batch": batch,
            "precision": "bfloat16 autocast" if autocast else "float32", "device": str(dev),
            "threads": torch.get_num_threads(), "s_per_step": round(s, 3), "img_per_s": round(batch / s, 1),
            "loss_first_last": [round(losses[0], 3), round(losses[-1], 3)]}


def train_step_bench(configs=CONFIGS, device: str = "cpu", iters: int = 4, threads: int | None = None) -> list[dict]:
    if threads:
        torch.set_num_threads(threads)  # as the training process's --threads
    out = []
    for cfg in configs:
        for autocast in (False, True):
            res = measure(*cfg, autocast=autocast, device=device, iters=iters)
            print(json.dumps(res), flush=True)
            out.append(res)
    return out
