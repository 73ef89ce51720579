"""Test-wide settings: single-threaded BLAS (the machine has 2 shared cores; threaded BLAS made small
least-squares fits up to 12x slower here). Must run before numpy is imported."""
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
