"""A loaded network run by ONNX Runtime on the CPU: the same inputs and outputs as the module.

Why: on this machine's two cores ONNX Runtime ran SegNet's forward pass in well under torch's
time even after torch's Conv+BN folding and channels-last (docs/BENCHMARKS.md, "ONNX Runtime for
the networks"), and it degrades less when the renderer's threads share the cores.

The module is traced once (torch.onnx's TorchScript exporter, in memory; nothing is written to
disk) with the axes named in ``dynamic`` left free, and the session is checked against the module
on the example input and on one grown along the free axes (a trace keeps Python branches taken
on sizes); ``ort_cpu`` gives None whenever anything fails or disagrees, and the caller
keeps the torch module. Traced graphs are kept per process by the weights' digest, so building a
second detector in one process costs no second export.
"""
from __future__ import annotations

import hashlib
import importlib.util
import io
import logging
import warnings

import numpy as np
import torch
import torch.nn as nn

log = logging.getLogger(__name__)

_graphs: dict[str, tuple[bytes, list[str], bool]] = {}  # digest of (weights, input spec) -> (graph, output names, dict?)


def available() -> bool:
    return importlib.util.find_spec("onnxruntime") is not None


def _digest(model: nn.Module, example: torch.Tensor, dynamic: dict[int, str]) -> str:
    h = hashlib.sha256(type(model).__qualname__.encode())
    for name, t in model.state_dict().items():
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    h.update(repr((tuple(example.shape), sorted(dynamic.items()), torch.__version__)).encode())
    return h.hexdigest()


def _export(model: nn.Module, example: torch.Tensor, dynamic: dict[int, str]) -> tuple[bytes, list[str], bool]:
    """-> (serialised graph, its output names, whether the module returns a dict of them)."""
    with torch.no_grad():
        out = model(example)
    names = list(out) if isinstance(out, dict) else ["output"]  # the exporter names outputs in return order
    buf = io.BytesIO()
    with warnings.catch_warnings():  # the exporter warns about its own deprecation and about traced shapes
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (example,), buf, input_names=["input"], output_names=names,
                          dynamic_axes={"input": dynamic, **{n: dict(dynamic) for n in names}} if dynamic else None,
                          dynamo=False, opset_version=17)
    return buf.getvalue(), names, isinstance(out, dict)


def _resized(example: torch.Tensor, dynamic: dict[int, str]) -> torch.Tensor:
    """example with each free axis grown (the batch by 1, others by 32: strided networks need
    multiples of 32), the values repeated."""
    shape = [n + (1 if axis == 0 else 32) if axis in dynamic else n for axis, n in enumerate(example.shape)]
    reps = [-(-m // n) for m, n in zip(shape, example.shape)]
    return example.repeat(*reps)[tuple(slice(0, m) for m in shape)].contiguous()


class OrtModule(nn.Module):
    """Calls like the traced module: a (B, C, H, W) float tensor in, a tensor or a dict of
    tensors out (on the CPU, float32)."""

    def __init__(self, session, names: list[str], as_dict: bool):
        super().__init__()
        self.session, self.names, self.as_dict = session, names, as_dict

    def forward(self, x: torch.Tensor):
        arr = np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)
        outs = [torch.from_numpy(o) for o in self.session.run(self.names, {"input": arr})]
        return dict(zip(self.names, outs)) if self.as_dict else outs[0]


def session_options(threads: int):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = max(1, threads)
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # idle pool threads sleep instead of spinning: the renderer and OpenCV run next on the same cores
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return so


def ort_cpu(model: nn.Module, example: torch.Tensor, dynamic: dict[int, str] | None = None,
            tol: float = 1e-3) -> OrtModule | None:
    """An eval-mode CPU model -> an OrtModule with its inputs and outputs, or None (no
    onnxruntime, an export or session failure, outputs off by more than tol x their scale).
    dynamic: input axes left free, e.g. {0: "batch", 2: "h", 3: "w"}."""
    if not available() or model.training or next(model.parameters()).device.type != "cpu":
        return None
    from workers.nets.inference import checked_copy

    dynamic = dict(dynamic or {})

    def build() -> OrtModule:
        import onnxruntime as ort

        key = _digest(model, example, dynamic)
        if key not in _graphs:
            _graphs[key] = _export(model, example, dynamic)
        graph, names, as_dict = _graphs[key]
        session = ort.InferenceSession(graph, session_options(torch.get_num_threads()),
                                       providers=["CPUExecutionProvider"])
        return OrtModule(session, names, as_dict)

    # a trace keeps Python branches taken on sizes: the free axes are checked at another size too
    inputs = [example] + ([_resized(example, dynamic)] if dynamic else [])
    return checked_copy(model, build, inputs, tol, "onnxruntime")
