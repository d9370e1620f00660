"""dtrepro: a simulation reproduction of the digital-twin-driven AUV swarm paper (Yan et al.)."""

import os as _os

# The numerical work is many small dense problems (8x8 states, 68x68 Gram matrices): threaded
# BLAS only adds overhead there and oversubscribes cores when runs go in parallel (Monte-Carlo
# sweeps). Users can still override these before importing dtrepro.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
