"""`cadpose bench train-step`: each case runs real training steps, in both precisions."""
from __future__ import annotations

import pytest

from workers.bench.train_step import measure


# PoseNet at batch 8: at 2 its batch-norm statistics make four steps' loss too noisy to fall reliably
@pytest.mark.parametrize("net,backbone,w,h,batch", [("segnet", "mobilenet_v3_small", 128, 96, 2),
                                                    ("posenet", "mobilenet_v3_small", 64, 64, 8)])
@pytest.mark.parametrize("autocast", [False, True])
def test_each_case_trains_on_its_batch(net, backbone, w, h, batch, autocast):
    res = measure(net, backbone, w, h, batch=batch, autocast=autocast, iters=3, warmup=1)
    assert res["precision"] == ("bfloat16 autocast" if autocast else "float32") and res["device"] == "cpu"
    assert res["s_per_step"] > 0 and res["img_per_s"] == pytest.approx(batch / res["s_per_step"], rel=0.05)
    first, last = res["loss_first_last"]
    assert last < first  # four optimiser steps on one batch lower its loss: the losses and gradients are live
