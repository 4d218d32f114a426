"""handdb: the command line and configuration (the libraries live in the sibling packages)."""

import os
from importlib.metadata import PackageNotFoundError, version

# numba's parallel kernels run on OpenMP threads that spin while they wait.  On a machine
# whose cores are shared (capture daemons beside each other, a CI box) the spinning costs
# 2-25x in wall and CPU time, so they wait passively unless the user chose otherwise.
# Set here, before anything loads the OpenMP runtime; the daemons inherit it.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

try:
    __version__ = version("handdb")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+src"
