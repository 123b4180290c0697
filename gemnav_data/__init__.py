"""GemNav data side: recordings -> frame store -> Parquet manifests.

Imports and runs without torch, transformers or peft.
"""

__version__ = "0.1.0"
