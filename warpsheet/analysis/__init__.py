"""What is computed from states and runs: linear stability, steady states by Newton-Krylov,
continuation, flow fields, permeation error, the shape classifier, pictures, run summaries."""
