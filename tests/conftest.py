"""Suite-wide settings, applied before any test module imports numpy, pygame or matplotlib."""

import os

# One BLAS thread per process: the fits are small, so threads only add contention on the 2-core CI
# machine, and results then do not depend on the thread count. Headless rendering and plotting.
for name, value in {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "SDL_VIDEODRIVER": "dummy",
    "MPLBACKEND": "Agg",
}.items():
    os.environ.setdefault(name, value)
