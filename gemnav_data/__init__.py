"""GemNav data side: recordings -> frame store -> Parquet manifests.

Imports and runs without torch, transformers or peft. ``load_manifest(path)`` reads a manifest
for analysis (categoricals, (8, 2) waypoint arrays, resolvable image paths); it is imported on
first use, so that ``import gemnav_data`` (and every ``--help``) stays light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gemnav_data.manifest import load_manifest

__version__ = "0.1.0"
__all__ = ["__version__", "load_manifest"]


def __getattr__(name: str) -> Any:
    if name == "load_manifest":
        from gemnav_data.manifest import load_manifest

        return load_manifest
    raise AttributeError(f"module 'gemnav_data' has no attribute {name!r}")
