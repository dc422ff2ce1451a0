"""One place for the kernel compiler's settings.

fastmath without 'nnan'/'ninf': the kernel relies on NaN meaning "no voltage
override" and on NaN checks in the safety path, which full fastmath would
silently delete. error_model='numpy' removes Python's division-by-zero checks
from the hot loop (they block vectorisation). ``cache=True`` keeps the CLI's
cold start to the cost of loading cached machine code.
"""

from functools import partial

from numba import njit

FASTMATH = frozenset({"nsz", "arcp", "contract", "afn", "reassoc"})

kernel = partial(njit, fastmath=set(FASTMATH), cache=True, error_model="numpy")
inline_kernel = partial(njit, inline="always", fastmath=set(FASTMATH), cache=True,
                        error_model="numpy")
