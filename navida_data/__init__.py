"""navida-data: HPAC-chunked IDS and VLN training data for NaVIDA."""

__version__ = "0.1.0"

FORMAT_VERSION = 1
"""Version of the on-disk dataset layout (manifest, shard names, schemas)."""
