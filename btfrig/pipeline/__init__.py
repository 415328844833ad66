"""btfrig.pipeline: the end-to-end job, Dask batches and the report."""
