"""Prefect flows over the DVC pipeline: the pipeline itself, scheduled ingest, Dask-mapped prediction."""
