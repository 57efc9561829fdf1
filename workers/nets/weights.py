"""Network weights on disk: safetensors (no pickle), with the config as JSON metadata.

``.pt``/``.pth`` files (torchvision's format) are read with ``torch.load(weights_only=True)``,
which refuses arbitrary objects: an untrusted file is never unpickled.
"""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import torch

SHIPPED_DIR = Path(__file__).resolve().parents[1] / "weights"  # the checkpoints shipped in the repo


class JsonConfig:
    """Mixin for a network's dataclass config, stored as checkpoint metadata: to_dict / from_dict
    (keys the class does not know are ignored, so older checkpoints still load; categories,
    a JSON list, comes back as a tuple)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        d = dict(d)
        d["categories"] = tuple(d.get("categories", ()))
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


def save_checkpoint(path: str | Path, state_dict: dict, meta: dict) -> Path:
    """Write tensors (made contiguous, on CPU) + meta (JSON-serialisable) to a .safetensors file."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().to("cpu").contiguous() for k, v in state_dict.items()}
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp), metadata={"cadpose": json.dumps(meta)})
    tmp.replace(path)  # a crash mid-write never leaves a truncated checkpoint
    return path


def load_checkpoint(path: str | Path, tensors: bool = True) -> tuple[dict, dict]:
    """-> (state_dict, meta) of a file written by save_checkpoint (tensors=False: the meta alone,
    the state dict empty, nothing read but the header)."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no weights file at {path}")
    with safe_open(str(path), framework="pt") as f:
        meta = json.loads((f.metadata() or {}).get("cadpose", "{}"))
        sd = {k: f.get_tensor(k) for k in f.keys()} if tensors else {}
    return sd, meta


def load_state_dict(path: str | Path) -> dict:
    """A state dict from .safetensors or a torchvision .pt/.pth (weights_only: no pickle objects)."""
    path = Path(path)
    if path.suffix == ".safetensors":
        return load_checkpoint(path)[0]
    obj = torch.load(str(path), map_location="cpu", weights_only=True)
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict):
        raise ValueError(f"{path} holds no state dict")
    return obj


def resolve_device(device: str) -> torch.device:
    """CADPOSE_DEVICE (and a training run's TrainParams.device): "auto" = cuda when torch sees one,
    else cpu; or "cpu" / "cuda" / "cuda:N". Asking for a GPU torch cannot see is a ValueError at
    once (a GPU run should not fail at its first tensor, nor crawl on the CPU unnoticed)."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except RuntimeError:
        dev = None
    if dev is None or dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu', 'cuda' or 'auto', got {device!r}")
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: torch {torch.__version__} sees no CUDA GPU here")
    return dev


def load_network(path: str | Path, kind: str, config_cls, model_cls, device: str = "auto"):
    """A network from a save_checkpoint file whose meta says `kind`, on `device`, in eval mode.
    -> (model, config); ValueError for another kind, FileNotFoundError when missing."""
    sd, meta = load_checkpoint(path)
    if meta.get("kind") != kind:
        raise ValueError(f"{path} is not a {kind} checkpoint (kind={meta.get('kind')!r})")
    config = config_cls.from_dict(meta["config"])
    model = model_cls(config)
    model.load_state_dict(sd)
    return model.to(resolve_device(device)).eval(), config
