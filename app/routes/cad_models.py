"""/v1/cad-models: upload (201, pending until a worker has rendered its cache), list, get, delete, preview."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, Request, UploadFile
from fastapi.responses import FileResponse, JSONResponse
from pydantic import BaseModel

from app.deps import SettingsDep
from app.errors import CadposeError, ErrorCode
from app.schemas import CadModelInfo
from app.uploads import read_limited

router = APIRouter(prefix="/v1/cad-models", tags=["cad-models"])


class CadModelList(BaseModel):
    data: list[CadModelInfo]
    count: int


def _catalog(settings):
    from cad_store.catalog import Catalog  # SQLite + trimesh validation; no renderer, no torch

    return Catalog.from_settings(settings)


@router.post("", status_code=201, response_model=CadModelInfo)
async def upload_cad_model(
    settings: SettingsDep,
    file: Annotated[UploadFile, File(description="OBJ, GLB/GLTF, PLY, STL or OFF")],
    category: Annotated[str, Form()],
    name: Annotated[str | None, Form()] = None,
    units: Annotated[str, Form()] = "m",
    scale: Annotated[float | None, Form()] = None,
    up_axis: Annotated[str, Form()] = "+y",
    front_axis: Annotated[str, Form()] = "+z",
):
    data = await read_limited(file, settings.max_upload_bytes)
    info = _catalog(settings).add(data, file.filename or "upload.glb", category, name=name, units=units, scale=scale,
                                  up_axis=up_axis, front_axis=front_axis, source="api upload")
    return JSONResponse(info.model_dump(mode="json"), status_code=201)


@router.get("", response_model=CadModelList)
def list_cad_models(settings: SettingsDep, category: str | None = None) -> CadModelList:
    models = _catalog(settings).list(category=category)
    return CadModelList(data=models, count=len(models))


@router.get("/{cad_id}", response_model=CadModelInfo)
def get_cad_model(cad_id: str, settings: SettingsDep) -> CadModelInfo:
    return _catalog(settings).get(cad_id)


@router.delete("/{cad_id}", response_model=CadModelInfo)
def delete_cad_model(cad_id: str, settings: SettingsDep) -> CadModelInfo:
    catalog = _catalog(settings)
    info = catalog.get(cad_id)
    catalog.remove(cad_id)
    for p in list(settings.cache_dir.glob(f"*/{cad_id}-*.npz")) + [settings.meshes_dir / f"{cad_id}.preview.png"]:
        p.unlink(missing_ok=True)  # workers drop it from memory at their next reload
    return info


@router.get("/{cad_id}/preview.png", responses={200: {"content": {"image/png": {}}}})
def get_preview(cad_id: str, request: Request, settings: SettingsDep):
    info = _catalog(settings).get(cad_id)
    path = settings.meshes_dir / f"{cad_id}.preview.png"
    if not path.exists():
        raise CadposeError(ErrorCode.not_found, f"model '{cad_id}' is {info.status.value}; its preview exists once it is ready")
    return FileResponse(path, media_type="image/png")
