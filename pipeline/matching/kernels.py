"""Compiled (numba) kernels of the matcher's hot loops, each the exact scalar twin of a NumPy path.

The NumPy paths (`FleetMatcher._transition` + the argmax in `_viterbi`, the projection/dedupe in
`CandidateIndex.query`) build (n, C, C) and (n, k) temporaries with a dozen array passes each;
per step and bus those passes, not the arithmetic, are the cost. The kernels do the same
arithmetic in the same order in one pass (no fastmath: results are bit-identical, tested in
tests/pipeline/matching/test_kernels.py), so `MatchConfig.kernel = "numpy"` gives exactly the
same matches. ``cache=True``: compiled once per machine into numba's cache (``__pycache__`` beside
this file, or ``NUMBA_CACHE_DIR``), not per process.

numba is imported only when a matcher asks for ``kernel="numba"`` (`load`), so importing the
matching package stays cheap.
"""

from __future__ import annotations

from typing import Any


_NB: Any = None  # the compiled kernels, built on first use


def available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def load() -> Any:
    """The compiled kernels (the module `kernels_nb`: `viterbi_step`, `refine_candidates`)."""
    global _NB
    if _NB is None:
        from busride.pipeline.matching import kernels_nb

        _NB = kernels_nb
    return _NB
