"""The training loop every network here shares: AdamW, warm-up + cosine, clipped gradients,
progress bar, loss log, resumable checkpoints, safetensors at the end; on the CPU or a GPU
(TrainParams.device), optionally under bfloat16 autocast (TrainParams.autocast, a GPU's default).

Sample i of a run is drawn from SeedSequence([seed, i]) by the dataset alone, so a resumed run
sees exactly the samples a straight run would. ``<out>.resume.pt`` (model + optimiser + step, our
own file, read back with weights_only=True) is written every ``ckpt_every`` steps; losses go to
``<out>.log.jsonl``; the final weights to ``out`` with ``meta`` (config, run facts).
"""
from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from workers.nets.weights import load_checkpoint, resolve_device, save_checkpoint


@dataclass(frozen=True)
class TrainParams:
    steps: int = 4500
    batch: int = 16
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup: int = 200
    seed: int = 0
    ckpt_every: int = 250
    workers: int = 1  # sample-generating processes
    threads: int = 2  # torch threads of the training process
    device: str = "cpu"  # "cpu", "cuda" or "auto" (a GPU when torch sees one)
    autocast: bool | None = None  # bfloat16 autocast of the forward pass and losses; None: on a GPU only


def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bfloat16 convolutions natively (AVX512-BF16 or AMX, as oneDNN
    reports): only then does --autocast on pay on the CPU (measured: docs/BENCHMARKS.md)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def to_device(batch, dev: torch.device):
    """A batch (tensors in tuples, lists and dicts, as the datasets return them) on dev."""
    if isinstance(batch, torch.Tensor):
        return batch.to(dev, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, dev) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(to_device(v, dev) for v in batch)
    return batch


def warm_start(model: torch.nn.Module, init_weights: str | Path, kind: str, config, may_differ: tuple[str, ...] = (),
               reinit: tuple[str, ...] = ()) -> dict:
    """Load a finished checkpoint of the same kind and config into model, to continue from it under
    a fresh schedule (give the run a new seed so it draws new samples). may_differ: config fields
    the checkpoint may have otherwise (a convolutional network's input size: the weights are the
    same); reinit: state-dict key prefixes of submodules that keep their fresh initialisation
    (a head of another shape: every other weight must load). Returns what the new checkpoint's
    meta records of it ("init"): the model card's step count is the sum of the chain."""
    sd, meta = load_checkpoint(init_weights)
    if meta.get("kind") != kind:
        raise ValueError(f"{init_weights} is not a {kind} checkpoint")
    theirs = type(config).from_dict({**meta.get("config", {}), **{k: getattr(config, k) for k in may_differ}})
    if theirs != config:
        differ = [k for k in asdict(config) if getattr(theirs, k) != getattr(config, k)]
        raise ValueError(f"{init_weights} is not a {kind} checkpoint of this config (it differs in {', '.join(differ)})")

    def fresh(key: str) -> bool:
        return any(key.startswith(p) for p in reinit)

    missing, unexpected = model.load_state_dict({k: v for k, v in sd.items() if not fresh(k)}, strict=False)
    if [k for k in missing + unexpected if not fresh(k)]:
        raise ValueError(f"{init_weights} does not fit this network outside {list(reinit)}: {missing + unexpected}")
    return {"file": Path(init_weights).name, "steps_done": meta.get("steps_done"),
            "seed": meta.get("train", {}).get("seed"), "init": meta.get("init"),
            **({"reinit": list(reinit)} if reinit else {})}


class SeededSpriteDataset(torch.utils.data.Dataset):
    """Sample i of a run drawn from SeedSequence([seed, i]) over the sprite bank and a background
    bank; the bank (SeedSequence([seed, bank_key])) is built lazily in each DataLoader worker, the
    same everywhere. Subclasses say what one sample is (``sample``)."""

    bank_key = 10**9

    def __init__(self, sprites: list, categories: list[str], params, seed: int, length: int):
        self.sprites, self.categories, self.params, self.seed, self.length = sprites, categories, params, seed, length
        self._bank = None

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int):
        if self._bank is None:
            from workers.training.scenes import BackgroundBank

            self._bank = BackgroundBank(np.random.default_rng(np.random.SeedSequence([self.seed, self.bank_key])))
        return self.sample(np.random.default_rng(np.random.SeedSequence([self.seed, int(i)])), self._bank)

    def sample(self, rng: np.random.Generator, bank):
        raise NotImplementedError


def lr_at(step: int, p: TrainParams) -> float:
    if step < p.warmup:
        return p.lr * (step + 1) / p.warmup
    q = (step - p.warmup) / max(1, p.steps - p.warmup)
    return p.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, q)))


def sprite_run(catalog, sprite_dir: Path, sprite_params, params: TrainParams, progress: bool = True):
    """A training run's start: torch's threads and seed from params, the catalog's sprite bank
    (rendered where missing). -> (sprites, their categories sorted)."""
    from workers.training.sprites import build_sprite_bank

    torch.set_num_threads(params.threads)
    torch.manual_seed(params.seed)
    sprites = build_sprite_bank(catalog, sprite_dir, sprite_params, progress=progress)
    return sprites, sorted({s.category for s in sprites})


def frozen_modules(model: torch.nn.Module, train_only: tuple[str, ...]) -> list[torch.nn.Module]:
    """The top-level submodules of model not named in train_only (every one trained when it is
    empty); an unknown name is a ValueError, so a typo cannot freeze the whole network."""
    if not train_only:
        return []
    names = dict(model.named_children())
    unknown = sorted(set(train_only) - set(names))
    if unknown:
        raise ValueError(f"no submodule {unknown} to train; the network has {sorted(names)}")
    return [m for n, m in names.items() if n not in train_only]


def train(model: torch.nn.Module, loss_fn, dataset, params: TrainParams, out: Path, meta: dict,
          resume: bool = True, progress: bool = True, desc: str = "train", show=("total",),
          init: dict | None = None, train_only: tuple[str, ...] = ()) -> Path:
    """loss_fn(model, batch) -> dict of named scalar losses with 'total'. dataset[i] is sample i.
    init: warm_start's record of the checkpoint the model started from, kept in the meta.
    train_only: the top-level submodules trained (all when empty); the others keep their weights
    and their batch-norm statistics (held in eval mode), so their outputs stay the start's.
    The model is moved to params.device (the caller's copy is that module); the weights are saved
    from the CPU, so a checkpoint trained on a GPU loads anywhere."""
    dev = resolve_device(params.device)
    use_autocast = dev.type == "cuda" if params.autocast is None else bool(params.autocast)
    if use_autocast and dev.type == "cpu" and not cpu_has_native_bf16():
        warnings.warn("bfloat16 autocast on a CPU without AVX512-BF16 or AMX is emulated: measured about 3x slower "
                      "than float32 (SegNet at 512 x 384, batch 16: 17.9 against 6.1 s a step); --autocast off", stacklevel=2)
    model.to(dev)
    if init is not None:
        meta = {**meta, "init": init}
    frozen = frozen_modules(model, tuple(train_only))
    for m in frozen:
        m.requires_grad_(False)
    if train_only:
        meta = {**meta, "train_only": list(train_only)}
    from tqdm import tqdm

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    trainable = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(trainable, lr=params.lr, weight_decay=params.weight_decay)
    resume_path, log_path = out.with_suffix(".resume.pt"), out.with_suffix(".log.jsonl")
    step, wall = 0, 0.0
    if resume and resume_path.is_file():
        ck = torch.load(str(resume_path), map_location="cpu", weights_only=True)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])  # its state follows the parameters onto dev
        step, wall = int(ck["step"]), float(ck["wall"])
    loader = torch.utils.data.DataLoader(dataset, batch_size=params.batch,
                                         sampler=range(step * params.batch, params.steps * params.batch),
                                         num_workers=params.workers, prefetch_factor=4 if params.workers else None,
                                         pin_memory=dev.type == "cuda")
    model.train()
    for m in frozen:
        m.eval()
    bar = tqdm(total=params.steps, initial=step, desc=desc, unit="step", disable=not progress)
    t0 = time.perf_counter() - wall

    def checkpoint():
        tmp = resume_path.with_suffix(".tmp")
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step,
                    "wall": time.perf_counter() - t0}, str(tmp))
        tmp.replace(resume_path)

    with log_path.open("a") as log:
        for batch in loader:
            for g in opt.param_groups:
                g["lr"] = lr_at(step, params)
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=use_autocast):
                losses = loss_fn(model, to_device(batch, dev))
            opt.zero_grad(set_to_none=True)
            losses["total"].backward()
            torch.nn.utils.clip_grad_norm_(trainable, 5.0)
            opt.step()
            step += 1
            rec = {"step": step, "lr": round(lr_at(step - 1, params), 6), "wall_s": round(time.perf_counter() - t0, 1),
                   **{k: round(float(v), 5) for k, v in losses.items()}}
            log.write(json.dumps(rec) + "\n")
            bar.set_postfix({k: f"{rec[k]:.3f}" for k in show if k in rec})
            bar.update(1)
            if step % params.ckpt_every == 0 or step == params.steps:
                log.flush()
                checkpoint()
    bar.close()
    ran = {**asdict(params), "device": str(dev), "autocast": use_autocast}  # what it ran on, not what was asked
    meta = {**meta, "train": ran, "steps_done": step, "wall_s": round(time.perf_counter() - t0, 1)}
    return save_checkpoint(out, {k: v.detach().cpu() for k, v in model.state_dict().items()}, meta)
