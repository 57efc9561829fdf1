"""`cadpose bench gpu`: the rotation network's training throughput and inference latency on CUDA
(batch 1 and 64, bfloat16 autocast), for the paper's ResNet50 at 224 px and the shipped MobileNetV3
variant at its 192 px crop. Synthetic inputs: this measures the network, not the data pipeline.
Prints one JSON line per configuration; on a machine without CUDA it says so and measures nothing.

measure() takes any device, so the same steps (the proposed variant's losses, mixed precision,
the optimiser step) are exercised on the CPU by the tests. The precision is the training loop's
on a GPU (workers/training/loop.py: bfloat16 autocast, no gradient scaler), so the img/s measured
is what `cadpose train pose --device cuda` gets from the network.
"""
from __future__ import annotations

import json
import time

import torch

from workers.nets.pose_losses import PoseLossWeights, pose_loss
from workers.nets.posenet import PoseNet, PoseNetConfig
from workers.nets.weights import resolve_device

CONFIGS = (("resnet50", 224), ("mobilenet_v3_small", 192))


def _sync(dev: torch.device):
    if dev.type == "cuda":
        torch.cuda.synchronize()


def _time(fn, iters: int, dev: torch.device) -> float:
    for _ in range(min(3, iters)):
        fn()
    _sync(dev)
    t = time.perf_counter()
    for _ in range(iters):
        fn()
    _sync(dev)
    return (time.perf_counter() - t) / iters


def pose_training_case(backbone: str, size: int, batch: int, dev: torch.device):
    """The proposed variant on `dev` (10 categories), a synthetic batch and its loss function:
    (model, images, loss_of(outputs) -> total). Shared with `cadpose bench train-step`."""
    model = PoseNet(PoseNetConfig(backbone=backbone, variant="proposed", input_size=size,
                                  categories=tuple("abcdefghij"))).to(dev)
    weights = PoseLossWeights.for_variant("proposed")
    g = torch.Generator(device=dev).manual_seed(0)
    x = torch.rand(batch, 3, size, size, device=dev, generator=g) * 255
    target = {k: torch.rand(batch, device=dev, generator=g) * r - o for k, (r, o) in
              {"azimuth": (360, 0), "elevation": (120, 30), "inplane": (40, 20)}.items()}
    target["category"] = torch.randint(0, 10, (batch,), device=dev, generator=g)
    return model, x, lambda out: pose_loss(out, target, weights)["total"]


def measure(backbone: str, size: int, device: str = "cuda", iters: int = 20, batch: int = 64) -> dict:
    """Training img/s at `batch` and inference ms at batch 1 and `batch`, mixed precision."""
    dev = resolve_device(device)
    cuda = dev.type == "cuda"
    model, x, loss_of = pose_training_case(backbone, size, batch, dev)
    opt = torch.optim.AdamW(model.parameters(), 1e-3)
    losses = []

    def step():
        with torch.autocast(dev.type, dtype=torch.bfloat16):
            loss = loss_of(model(x))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))

    if cuda:
        torch.cuda.reset_peak_memory_stats()
    model.train()
    t_train = _time(step, iters, dev)
    model.eval()
    res = {"backbone": backbone, "input": size,
           "device": torch.cuda.get_device_name(dev) if cuda else "cpu",
           f"train_img_per_s_b{batch}": round(batch / t_train, 1),
           "loss_first_last": [round(losses[0], 3), round(losses[-1], 3)]}
    for b in (1, batch):
        xb = x[:b]

        def infer():
            with torch.inference_mode(), torch.autocast(dev.type, dtype=torch.bfloat16):
                model(xb)

        res[f"infer_ms_b{b}"] = round(_time(infer, iters, dev) * 1000, 3)
    if cuda:
        res["max_mem_mb"] = round(torch.cuda.max_memory_allocated(dev) / 2**20, 1)
    return res


def gpu_pose_bench(configs=CONFIGS, iters: int = 20) -> list[dict]:
    if not torch.cuda.is_available():
        print(json.dumps({"cuda": False, "note": "no CUDA device: nothing measured"}))
        return []
    out = []
    for backbone, size in configs:
        res = measure(backbone, size, "cuda", iters)
        print(json.dumps(res), flush=True)
        out.append(res)
    return out
