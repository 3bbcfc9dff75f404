"""Training and evaluation of a small VLN + IDS model on navida-data shards (the ``train`` extra: torch)."""
