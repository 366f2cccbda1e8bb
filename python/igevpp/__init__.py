"""igevpp: the IGEV++ family of stereo networks and their tools, built on the igev_ext ops.

The console command ``igev`` (:mod:`igevpp.cli`) runs the tools; ``igev bench``
compares every op's native kernels with its pure-torch reference.
"""

__version__ = "0.1.0"
