"""GemNav data side: recordings -> frame store -> Parquet manifests.

Imports and runs without torch, transformers or peft. ``load_manifest(path)`` reads a manifest
for analysis (categoricals, (8, 2) waypoint arrays, resolvable image paths).
"""

from gemnav_data.manifest import load_manifest

__version__ = "0.1.0"
__all__ = ["__version__", "load_manifest"]
