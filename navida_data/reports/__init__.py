"""Read-only views of a dataset: ``stats`` (tables and figures), ``validate``, ``inspect`` (one
sample's contact sheet) and ``site`` (the static HTML report)."""
