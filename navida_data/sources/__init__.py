"""Input adapters. Each turns one external format into :class:`~navida_data.sources.base.Episode`s."""
