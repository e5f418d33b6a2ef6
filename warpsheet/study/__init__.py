"""Studies of many runs: the runs table, sweeps on Dask, quasi-static ramps, batched
ensembles, and the overlays drawn over branches."""
