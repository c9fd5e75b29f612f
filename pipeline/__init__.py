"""EgoZero pipeline engine: content-hashed, cached stages over Zarr episodes, run on Dask.

Engine modules (their code is *not* part of any stage's fingerprint): ``hashing``,
``stage``, ``cache``, ``sources``, ``executors``, ``runner``, ``tasks``, ``cli``.
Library modules a stage may import (``camera``, ``se3``, ...) *are* fingerprinted.
"""
