"""``python -m igevpp.train`` (and ``torchrun --nproc_per_node N -m igevpp.train``): ``igev train``.

The code is the package :mod:`igevpp.training`; this module is its entry point and keeps the names
other code imports from here (``igevpp.bench`` takes ``sequence_loss`` and ``training_convolutions``).
"""

import sys

from .training import *  # noqa: F401,F403  (the public names of igevpp.training, as before the split)
from .training import __all__, main

if __name__ == "__main__":
    sys.exit(main())
