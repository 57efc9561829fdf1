"""The catalog: CAD model metadata in SQLite, mesh files in a directory.

Identity is the content hash of the uploaded file: adding the same bytes twice returns the same
model. Categories are free-text slugs, created on first use.
"""
from __future__ import annotations

import hashlib
import re
import sqlite3
import threading
from datetime import datetime, timezone
from pathlib import Path

from app.errors import CadposeError, ErrorCode
from app.schemas import CadModelInfo, CadModelStatus
from cad_store.ingest import PreparedModel, file_type_of, prepare_model, unit_scale

_SLUG = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,63}$")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS models (
    cad_id TEXT PRIMARY KEY, name TEXT NOT NULL, category TEXT NOT NULL, status TEXT NOT NULL,
    file_type TEXT NOT NULL, units TEXT NOT NULL, scale REAL NOT NULL,
    up_axis TEXT NOT NULL, front_axis TEXT NOT NULL,
    ext_x REAL, ext_y REAL, ext_z REAL, faces INTEGER, vertices INTEGER,
    source TEXT, license TEXT, created_at TEXT NOT NULL, cached_bins INTEGER DEFAULT 0
);
CREATE INDEX IF NOT EXISTS models_category ON models(category);
"""


def category_slug(category: str) -> str:
    slug = category.strip().lower().replace(" ", "_")
    if not _SLUG.match(slug):
        raise CadposeError(
            ErrorCode.invalid_request,
            f"category '{category}' is not a slug: use 1-64 of a-z, 0-9, '_' and '-', starting with a letter or digit",
        )
    return slug


def content_id(data: bytes) -> str:
    return "cad_" + hashlib.sha256(data).hexdigest()[:20]


class Catalog:
    """add / list / get / remove over one data directory. Safe to open from several processes."""

    def __init__(self, db_path: Path, meshes_dir: Path, max_faces: int = 2_000_000, render_max_faces: int = 50_000):
        self.db_path = Path(db_path)
        self.meshes_dir = Path(meshes_dir)
        self.max_faces = max_faces
        self.render_max_faces = render_max_faces
        self.db_path.parent.mkdir(parents=True, exist_ok=True)
        self.meshes_dir.mkdir(parents=True, exist_ok=True)
        with self._connect() as db:
            db.executescript(_SCHEMA)

    @classmethod
    def from_settings(cls, settings) -> "Catalog":
        return cls(settings.catalog_db, settings.meshes_dir, settings.max_mesh_faces, settings.render_max_faces)

    def watcher(self) -> "CatalogWatcher":
        return CatalogWatcher(self.db_path)

    def _connect(self) -> sqlite3.Connection:
        db = sqlite3.connect(self.db_path, timeout=30)
        db.row_factory = sqlite3.Row
        return db

    def add(
        self,
        data: bytes,
        filename: str,
        category: str,
        name: str | None = None,
        units: str = "m",
        scale: float | None = None,
        up_axis: str = "+y",
        front_axis: str = "+z",
        source: str = "",
        license: str = "",
    ) -> CadModelInfo:
        """Validate (mesh_invalid on failure), store the file, record it as `pending`."""
        file_type = file_type_of(filename)
        slug = category_slug(category)
        s = unit_scale(units, scale)
        cad_id = content_id(data)
        existing = self._row(cad_id)
        if existing is not None:
            return existing
        prepared = prepare_model(data, file_type, s, up_axis, front_axis, self.max_faces, self.render_max_faces)
        path = self.mesh_path(cad_id, file_type)
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(data)
        tmp.replace(path)
        now = datetime.now(timezone.utc).isoformat()
        with self._connect() as db:
            db.execute(
                "INSERT OR IGNORE INTO models VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,0)",
                (cad_id, name or Path(filename).stem, slug, CadModelStatus.pending.value, file_type, units, s,
                 up_axis, front_axis, *prepared.extents_m, prepared.n_faces, prepared.n_vertices, source, license, now),
            )
        return self.get(cad_id)

    def _row(self, cad_id: str) -> CadModelInfo | None:
        with self._connect() as db:
            row = db.execute("SELECT * FROM models WHERE cad_id = ?", (cad_id,)).fetchone()
        return None if row is None else _info(row)

    def get(self, cad_id: str) -> CadModelInfo:
        info = self._row(cad_id)
        if info is None:
            raise CadposeError(ErrorCode.not_found, f"no CAD model with id '{cad_id}'")
        return info

    def list(self, category: str | None = None, status: CadModelStatus | None = None) -> list[CadModelInfo]:
        query, args = "SELECT * FROM models WHERE 1=1", []
        if category is not None:
            query += " AND category = ?"
            args.append(category)
        if status is not None:
            query += " AND status = ?"
            args.append(status.value)
        with self._connect() as db:
            rows = db.execute(query + " ORDER BY category, name, cad_id", args).fetchall()
        return [_info(r) for r in rows]

    def categories(self) -> list[str]:
        with self._connect() as db:
            return [r[0] for r in db.execute("SELECT DISTINCT category FROM models ORDER BY category")]

    def remove(self, cad_id: str) -> None:
        info = self.get(cad_id)
        with self._connect() as db:
            db.execute("DELETE FROM models WHERE cad_id = ?", (cad_id,))
        self.mesh_path(cad_id, info.file_type).unlink(missing_ok=True)

    def set_status(self, cad_id: str, status: CadModelStatus, cached_bins: int | None = None) -> None:
        with self._connect() as db:
            if cached_bins is None:
                db.execute("UPDATE models SET status = ? WHERE cad_id = ?", (status.value, cad_id))
            else:
                db.execute(
                    "UPDATE models SET status = ?, cached_bins = ? WHERE cad_id = ?", (status.value, cached_bins, cad_id)
                )

    def mesh_path(self, cad_id: str, file_type: str) -> Path:
        return self.meshes_dir / f"{cad_id}.{file_type}"

    def load_prepared(self, info: CadModelInfo) -> PreparedModel:
        data = self.mesh_path(info.cad_id, info.file_type).read_bytes()
        return prepare_model(
            data, info.file_type, info.scale, info.up_axis, info.front_axis, self.max_faces, self.render_max_faces
        )


class CatalogWatcher:
    """'Did anyone change the catalog since I last asked?' for ~10 us instead of a listing: SQLite's
    data_version moves whenever another connection (any process) commits, and this connection of
    its own never writes."""

    def __init__(self, db_path: Path):
        self._db = sqlite3.connect(db_path, timeout=30, check_same_thread=False)  # guarded by the lock
        self._lock = threading.Lock()
        self._seen: int | None = None

    def changed(self) -> bool:
        with self._lock:
            version = self._db.execute("PRAGMA data_version").fetchone()[0]
            changed, self._seen = version != self._seen, version
        return changed


def _info(row: sqlite3.Row) -> CadModelInfo:
    return CadModelInfo(
        cad_id=row["cad_id"], name=row["name"], category=row["category"], status=row["status"],
        file_type=row["file_type"], units=row["units"], scale=row["scale"], up_axis=row["up_axis"],
        front_axis=row["front_axis"], extents=[row["ext_x"], row["ext_y"], row["ext_z"]], faces=row["faces"],
        vertices=row["vertices"], source=row["source"] or "", license=row["license"] or "",
        created_at=row["created_at"], cached_bins=row["cached_bins"] or 0,
    )
