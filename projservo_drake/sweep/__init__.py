"""Headless regression sweeps: tasks, runs on a pool or a Dask cluster, summaries."""
