"""What ``torch.load(weights_only=True)`` may build of a checkpoint beyond tensors, and what this torch can do.

NumPy's arrays and scalars, under the running NumPy's names and the other NumPy's (2 renamed ``numpy.core``
``numpy._core``); whether ``torch.load`` works under ``skip_data`` here. ``discrl.training.checkpoint`` reads with
them.
"""

from __future__ import annotations

import functools
import io
import threading
from typing import Any

import torch

__all__ = ["numpy_globals", "SAFE_GLOBALS_LOCK", "skip_data_loads"]


def _alias(function: Any, module: str) -> Any:
    """``function`` under another module's name: what torch's allow-list of globals matches a pickle against."""
    def alias(*args: Any) -> Any:
        return function(*args)

    alias.__module__, alias.__name__, alias.__qualname__ = module, function.__name__, function.__name__
    return alias


def _numpy_globals() -> tuple[Any, ...]:
    """What ``torch.load(weights_only=True)`` needs, beyond tensors, to build NumPy arrays and their types:
    the array, its dtype and dtype classes, and the function pickle rebuilds an array with (which makes an
    empty array and fills it from bytes). ``numpy_globals`` caches it, built once per process: the same
    NumPy answers every read."""
    import numpy as np

    # the functions this NumPy's own pickles name (numpy.core.multiarray's before 2, numpy._core.multiarray's from
    # 2), asked of the pickles themselves: NumPy 1.26 has a numpy._core without its multiarray until imported
    reconstruct, scalar = np.ndarray((0,)).__reduce__()[0], np.float64(0.0).__reduce__()[0]
    found = [np.ndarray, np.dtype, reconstruct, scalar, bytes]  # bytes: b"", an empty array
    # and the same two under the other NumPy's name, for a file written by a NumPy before 2 read by one from 2,
    # or the other way round: torch allows a global by its module and name, which the alias carries
    other = "numpy.core.multiarray" if reconstruct.__module__.startswith("numpy._core") else "numpy._core.multiarray"
    found += [_alias(reconstruct, other), _alias(scalar, other)]
    dtypes = getattr(np, "dtypes", None)  # NumPy 1.25+: a class per dtype
    if dtypes is not None:
        found += [getattr(dtypes, name) for name in dir(dtypes) if name.endswith("DType")]
    return tuple(found)


# cached as functions of their own, not under ``@functools.cache``: mutation testing (bench/mutation.py) changes
# only undecorated functions; ``numpy_globals.__wrapped__`` and ``skip_data_loads.__wrapped__`` ask anew
numpy_globals = functools.cache(_numpy_globals)


# torch's list of allowed globals is one for the process, and ``safe_globals`` puts the previous list back on
# leaving: two threads reading at once (a sweep's) would take NumPy off each other's list in the middle of a read
SAFE_GLOBALS_LOCK = threading.Lock()


def _skip_data_loads() -> bool:
    """Whether this torch can ``torch.load`` under ``skip_data`` (leaving tensors' bytes unread): newer ones can;
    those that have ``skip_data`` for saving only raise inside it, and those before it have none.
    ``skip_data_loads`` caches it, asked once per process."""
    skip = getattr(torch.serialization, "skip_data", None)
    if skip is None:
        return False
    buffer = io.BytesIO()
    torch.save({"x": torch.zeros(1)}, buffer)
    buffer.seek(0)
    try:
        with skip():
            torch.load(buffer, map_location="cpu", weights_only=True)
    except RuntimeError:
        return False
    return True


skip_data_loads = functools.cache(_skip_data_loads)
