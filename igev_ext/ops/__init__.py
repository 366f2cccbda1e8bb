"""The ops, one module each (``<op>.py``: its wrapper, checks, fake, autograd, export formulation, verify case
and benchmark cases, registered in :data:`igev_ext._registry.OPS` on import, and the official-name drop-ins
built on it, in :data:`igev_ext._registry.DROP_INS`), and the geometry encodings built on them
(``encodings.py``, with their drop-ins; ``accumulated_lookup.py``). :func:`igev_ext._registry.discover`
imports them all."""
