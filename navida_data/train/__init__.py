"""Training on navida-data shards with PyTorch (the ``train`` extra: ``torch==2.13.0``).

:mod:`navida_data.train.loader` is the data side: :class:`~navida_data.train.loader.NavidaDataset`,
a torch ``IterableDataset`` over a dataset directory, and its :func:`~navida_data.train.loader.collate`.
"""
