"""Small matrices without BLAS threads: a scoped limit of the BLAS thread pools, never the environment.

The design model, the weight search and a run multiply and factor matrices of a few to a few hundred rows.
OpenBLAS hands such calls to its threads anyway, and on a machine with busy cores waking them costs far more
than the arithmetic (a 4 x 4 :func:`scipy.linalg.expm` took 10-14 ms instead of 20 us; see
docs/PERFORMANCE.md). :func:`single_blas_thread` runs a block with one BLAS thread (``threadpoolctl``) and
restores the previous thread counts when the block ends. The numbers do not change: for matrices this small
OpenBLAS computes on one thread anyway; the threads only wait (a test compares the design model both ways).

``OPENBLAS_NUM_THREADS`` and the other variables are not touched: code outside the block (the user's own)
keeps its threads.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["single_blas_thread"]


@contextmanager
def single_blas_thread() -> Iterator[None]:
    """Run the block with one thread in every BLAS library loaded at its start (the previous counts restored
    afterwards). A nested block limits the libraries loaded since the outer one began too; each entry costs
    about a millisecond (threadpoolctl looks the libraries up)."""
    from threadpoolctl import threadpool_limits

    limiter = threadpool_limits(limits=1, user_api="blas")
    try:
        yield
    finally:
        limiter.restore_original_limits()
