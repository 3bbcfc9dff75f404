"""The stages, in order: ingest, chunk, build-ids, build-vln; each is a set of per-shard jobs.

``engine`` runs jobs (local process pool or Ray), ``runner`` is the one per-shard runner of the
sample stages (resume, progress records, manifest entry), ``pipeline`` validates a pipeline file and
``build`` runs every stage of it under one dataset lock.
"""
