"""Tests of the Prefect flows, deployments and the Dask fan-out."""
