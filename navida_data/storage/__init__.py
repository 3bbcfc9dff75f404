"""A dataset directory on disk: Arrow schemas, atomic Parquet shards, the manifest and card, the
names of every file (``layout``) and the rules for owning and locking a directory."""
