"""``ingest mcap``: robot logs (MCAP files, rosbag2 directories) as trajectories of atomic actions.

- :mod:`~navida_data.sources.mcap.source`: the source (``McapConfig``, ``McapSource``): planning,
  episodes, loading their frames;
- :mod:`~navida_data.sources.mcap.logs`: reading the files linearly, robust to damage;
- :mod:`~navida_data.sources.mcap.decode`: message decoders per channel;
- :mod:`~navida_data.sources.mcap.topics`: which topics are images and poses, and how to read them.
"""
