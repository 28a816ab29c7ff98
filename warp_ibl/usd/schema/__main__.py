"""``python -m warp_ibl.usd.schema``: regenerate the schema's generated files from schema.usda."""

from . import regenerate

regenerate()
