"""``GET /v1/methods``: the methods and each option's type, choices, default and range."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from service.deps import require_api_key
from service.errors import problem_responses
from service.schemas import (
    ExportParams,
    FlattenParams,
    MethodInfo,
    MethodsResponse,
    method_descriptions,
)

router = APIRouter(prefix="/v1", tags=["methods"], dependencies=[Depends(require_api_key)])


@router.get("/methods", operation_id="list_methods", response_model=MethodsResponse,
            summary="Flattening methods and their parameters",
            responses=problem_responses(401))
async def list_methods() -> MethodsResponse:
    def properties(model: type) -> dict[str, dict]:
        schema = model.model_json_schema()
        return {name: {k: v for k, v in prop.items() if k != "title"}
                for name, prop in schema["properties"].items()}

    return MethodsResponse(
        methods=[MethodInfo(name=name, description=text)
                 for name, text in method_descriptions().items()],
        parameters=properties(FlattenParams), export_parameters=properties(ExportParams))
