"""``python -m warp_ibl.scene.schema``: regenerate the schema's generated files from schema.usda."""

from . import regenerate

regenerate()
