"""`cadpose bench gpu`: the rotation network's training throughput and inference latency on CUDA
(batch 1 and 64, fp16 autocast), for the paper's ResNet50 and the shipped MobileNetV3 variant.
Synthetic inputs: this measures the network, not the data pipeline. Prints one JSON line per
configuration; on a machine without CUDA it says so and measures nothing.
"""
from __future__ import annotations

import json
import time

import torch

from workers.nets.pose_losses import PoseLossWeights, pose_loss
from workers.nets.posenet import PoseNet, PoseNetConfig


def _sync():
    torch.cuda.synchronize()


def _time(fn, iters: int) -> float:
    for _ in range(3):
        fn()
    _sync()
    t = time.perf_counter()
    for _ in range(iters):
        fn()
    _sync()
    return (time.perf_counter() - t) / iters


def gpu_pose_bench(backbones=("resnet50", "mobilenet_v3_small"), size: int = 128, iters: int = 20) -> list[dict]:
    if not torch.cuda.is_available():
        print(json.dumps({"cuda": False, "note": "no CUDA device: nothing measured"}))
        return []
    dev = torch.device("cuda")
    out = []
    for bb in backbones:
        cfg = PoseNetConfig(backbone=bb, variant="proposed", input_size=size, categories=tuple("abcdefghij"))
        model = PoseNet(cfg).to(dev)
        weights = PoseLossWeights.for_variant("proposed")
        opt = torch.optim.AdamW(model.parameters(), 1e-3)
        scaler = torch.amp.GradScaler("cuda")
        x = torch.rand(64, 3, size, size, device=dev) * 255
        target = {k: torch.rand(64, device=dev) * r - o for k, (r, o) in
                  {"azimuth": (360, 0), "elevation": (120, 30), "inplane": (40, 20)}.items()}
        target["category"] = torch.randint(0, 10, (64,), device=dev)

        def step():
            with torch.autocast("cuda", dtype=torch.float16):
                loss = pose_loss(model(x), target, weights)["total"]
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()

        model.train()
        t_train = _time(step, iters)
        model.eval()
        res = {"backbone": bb, "input": size, "device": torch.cuda.get_device_name(0),
               "train_img_per_s_b64_fp16": round(64 / t_train, 1)}
        for b in (1, 64):
            xb = x[:b]

            def infer():
                with torch.inference_mode(), torch.autocast("cuda", dtype=torch.float16):
                    model(xb)

            res[f"infer_ms_b{b}_fp16"] = round(_time(infer, iters) * 1000, 3)
        res["max_mem_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
        print(json.dumps(res))
        out.append(res)
    return out
