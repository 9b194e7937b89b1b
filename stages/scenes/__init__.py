"""Scenes: generated maps (``maps``), imported ones (``imports``), router graphs (``routers``,
Algorithm 1), their independent check (``checks``) and the per-map plan policies use (``plan``)."""
