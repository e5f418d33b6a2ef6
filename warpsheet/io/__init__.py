"""Files: run files (HDF5) with atomic commits and checkpoints, stability-mode files as
initial states, and USD movies."""
