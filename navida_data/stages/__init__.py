"""The stages, in order: ingest, chunk, build-ids, build-vln; each is a set of per-shard jobs.

``runner`` is the one per-shard runner of the sample stages (resume, progress records, manifest
entry) and ``build`` runs every stage of a pipeline (:mod:`navida_data.pipeline`) under one dataset
lock; the jobs run on an engine (:mod:`navida_data.engine`).
"""
