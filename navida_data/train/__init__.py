"""Training on navida-data shards with PyTorch (the ``train`` extra: ``torch==2.13.0``).

:mod:`navida_data.train.loader` is the data side: :class:`~navida_data.train.loader.NavidaDataset`,
a torch ``IterableDataset`` over a dataset directory, and its :func:`~navida_data.train.loader.collate`.
The reference model (:mod:`~navida_data.train.model`), its training with resumable checkpoints
(:mod:`~navida_data.train.trainer`), the closed-loop environment over the synthetic world
(:mod:`~navida_data.train.env`, :mod:`~navida_data.train.agent`), the VLN-CE metrics
(:mod:`~navida_data.train.metrics`) and the evaluations (:mod:`~navida_data.train.evaluate`) are the rest.
"""
