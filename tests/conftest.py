"""Suite-wide settings.

The pipelines run their own threads (tracking, local mapping) on a 2-core CI machine; numpy/scipy's
BLAS and OpenMP pools left at their defaults spin beside them and cost 2-3x the CPU
(benchmarks/bench_pipeline.py --per-thread).  ``fusionkit run`` caps them to one thread by default
(``--blas-threads``); the tests call the Python API, so the same cap is applied here for the session.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread() -> Iterator[None]:
    import numpy  # noqa: F401  (load the BLAS library so that its pool can be limited)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield
