"""MaterialX in USD stages: ``.mtlx`` documents composed through the session layer (``documents``) and MaterialX
shading networks authored as UsdShade prims reduced to ``Material`` / ``Texture`` (``networks``)."""

from .documents import attach_documents, mtlx_references, read_document, translate
from .networks import SURFACE_MODELS, read_material, surface_shader, uv_primvar

__all__ = ["SURFACE_MODELS", "attach_documents", "mtlx_references", "read_document", "read_material",
           "surface_shader", "translate", "uv_primvar"]  # fmt: skip
