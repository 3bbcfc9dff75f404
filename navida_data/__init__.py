"""navida-data: HPAC-chunked IDS and VLN training data for NaVIDA.

The data flows through the folders in this order::

    sources/   input formats (synthetic world, NaVIDA, StreamVLN, JanusVLN, VLN-CE, MCAP) -> episodes
    stages/    ingest -> chunk -> build-ids / build-vln, each a per-shard job run by an engine;
               ``build`` runs them all from a pipeline file
    storage/   what a dataset directory holds: schemas, atomic shards, the manifest, names, ownership
    reports/   stats, validate, inspect and the HTML report, all read-only over a dataset

``core/`` holds the paper's pure pieces (atomic actions, the action grammar, HPAC, NaVIDA's prompts,
the IDS variants, discretisation of pose tracks); ``reader`` and ``export`` are the consumer side
(samples with their images, trainers' formats) and ``train/`` the small reference model. ``cli/`` is
wiring only.
"""

__version__ = "0.1.0"

FORMAT_VERSION = 1
"""Version of the on-disk dataset layout (manifest, shard names, schemas)."""
