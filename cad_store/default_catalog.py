"""The default catalog shipped in the repo (cad_store/assets, CC0 with licence files).

assets/catalog.tsv lists each model with a realistic metric size: `size_dim` is the dimension
that gets `size_m` metres (height = along up, length = longest horizontal extent, scale = the
file is already metric and size_m is its scale factor). The kits' native units are arbitrary.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

from app.schemas import CadModelInfo
from cad_store.catalog import Catalog
from cad_store.ingest import load_parts

ASSETS = Path(__file__).parent / "assets"
MANIFEST = ASSETS / "catalog.tsv"


@dataclass(frozen=True)
class DefaultEntry:
    path: Path
    category: str
    name: str
    size_dim: str
    size_m: float
    up_axis: str
    front_axis: str
    license: str


def entries() -> list[DefaultEntry]:
    with MANIFEST.open() as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    return [
        DefaultEntry(ASSETS / r["path"], r["category"], r["name"], r["size_dim"], float(r["size_m"]),
                     r["up_axis"], r["front_axis"], r["license"])
        for r in rows
    ]


def metric_scale(entry: DefaultEntry, data: bytes) -> float:
    """Scale factor that gives the model its realistic size (file units -> metres)."""
    if entry.size_dim == "scale":
        return entry.size_m
    import numpy as np

    verts = np.concatenate([p.vertices for p in load_parts(data, entry.path.suffix[1:].lower())])
    ext = verts.max(axis=0) - verts.min(axis=0)
    up = "xyz".index(entry.up_axis[1])
    horizontal = [ext[i] for i in range(3) if i != up]
    native = ext[up] if entry.size_dim == "height" else max(horizontal)
    return entry.size_m / float(native)


def seed(catalog: Catalog, only_categories: set[str] | None = None) -> list[CadModelInfo]:
    """Add every default model (idempotent: content ids make re-adding a no-op)."""
    out = []
    for e in entries():
        if only_categories and e.category not in only_categories:
            continue
        data = e.path.read_bytes()
        out.append(
            catalog.add(
                data, e.path.name, e.category, name=e.name, scale=metric_scale(e, data), up_axis=e.up_axis,
                front_axis=e.front_axis, source=f"cad_store/assets/{e.path.relative_to(ASSETS)}", license=e.license,
            )
        )
    return out
