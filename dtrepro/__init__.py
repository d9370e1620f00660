"""dtrepro: a simulation reproduction of the digital-twin-driven AUV swarm paper (Yan et al.)."""

import os as _os
import platform as _platform

# The numerical work is many small dense problems (8x8 states, 68x68 Gram matrices): threaded
# BLAS only adds overhead there and oversubscribes cores when runs go in parallel (Monte-Carlo
# sweeps). Users can still override these before importing dtrepro.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")


def _cpu_flags() -> frozenset[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where there is none)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as handle:
            for line in handle:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


# The same bytes on every x86-64 CPU (tests/goldens, `make check`): numpy's AVX-512 loops and
# OpenBLAS's AVX-512 kernels round differently from the AVX2 ones, and one last digit in the flow
# estimate moves every later artifact. Both are held to the AVX2 paths (OpenBLAS's only where the
# CPU has AVX2 and FMA); a user who sets either variable before importing dtrepro keeps theirs.
# They must be set before numpy is imported. The manifest records them (NUMERIC_ENVIRONMENT).
if _platform.machine().lower() in ("x86_64", "amd64"):
    _os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL AVX512_SPR")
    if {"avx2", "fma"} <= _cpu_flags():
        _os.environ.setdefault("OPENBLAS_CORETYPE", "Haswell")

#: environment variables that change the numbers' last digits, recorded in every manifest
NUMERIC_ENVIRONMENT = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                       "NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE")

__version__ = "0.1.0"
