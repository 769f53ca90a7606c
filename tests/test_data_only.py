"""What ``torch.load(weights_only=True)`` is allowed to build of a checkpoint beyond tensors (NumPy's arrays under
either NumPy's names), built once per process, and the probe of whether this torch loads under ``skip_data``.

Each test asks ``discrl.training.data_only`` anew (its cache cleared before and after), so that what it checks is
built in the test, not taken from an earlier read."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from discrl.training import data_only
from discrl.training.checkpoint import read_checkpoint, write_checkpoint

DATA = Path(__file__).parent / "data"


@pytest.fixture(autouse=True)
def _built_anew() -> Iterator[None]:
    data_only.numpy_globals.cache_clear()
    yield
    data_only.numpy_globals.cache_clear()


def _numpy_state() -> dict[str, Any]:
    """Arrays, an empty one, a scalar, a dtype and a dtype's class: what NumPy 2 pickles name."""
    return {"returns": np.arange(4.0), "empty": np.zeros(0, np.int64), "best": np.float32(2.5),
            "kind": np.dtype("f4"), "kind_class": type(np.dtype("f8"))}


def test_numpy_globals_is_built_once_per_process_and_every_read_shares_it(tmp_path: Path) -> None:
    path = tmp_path / "latest.pt"
    write_checkpoint(_numpy_state(), path)
    for _ in range(3):
        assert read_checkpoint(path)["returns"].tolist() == [0.0, 1.0, 2.0, 3.0]
    assert data_only.numpy_globals.cache_info().misses == 1
    assert data_only.numpy_globals() is data_only.numpy_globals()


def test_arrays_scalars_and_dtypes_of_this_numpy_open_without_trust(tmp_path: Path) -> None:
    path = tmp_path / "latest.pt"
    write_checkpoint(_numpy_state(), path)
    state = read_checkpoint(path, trusted=False)
    assert state["returns"].tolist() == [0.0, 1.0, 2.0, 3.0] and state["returns"].dtype == np.float64
    assert state["empty"].shape == (0,) and state["empty"].dtype == np.int64
    assert state["best"] == np.float32(2.5) and type(state["best"]) is np.float32
    assert state["kind"] == np.dtype("f4") and state["kind_class"] is type(np.dtype("f8"))


def test_a_file_whose_arrays_name_numpy_core_opens_under_numpy_2() -> None:
    """tests/data/checkpoint_numpy1.pt, written under NumPy 1.26, names ``numpy.core.multiarray``'s functions."""
    state = read_checkpoint(DATA / "checkpoint_numpy1.pt", trusted=False)
    assert state["returns"].tolist() == [0.0, 1.0, 2.0] and state["best"] == np.float32(2.5)
    assert type(state["returns"]) is np.ndarray and type(state["best"]) is np.float32


def test_under_a_numpy_before_2_a_file_whose_arrays_name_numpy_core_under_its_new_name_opens(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """NumPy 1's pickles name ``numpy.core.multiarray``: what it allows must also hold NumPy 2's ``numpy._core``
    names, for a file from NumPy 2. A NumPy 1 is stood in for by an array and a scalar whose pickles name
    NumPy 1's module; the globals built then open a file this NumPy 2 writes."""
    reconstruct, scalar = np.ndarray((0,)).__reduce__()[0], np.float64(0.0).__reduce__()[0]

    def numpy1(function: Any) -> Any:
        def named(*args: Any) -> Any:
            return function(*args)
        named.__module__, named.__name__, named.__qualname__ = "numpy.core.multiarray", function.__name__, \
            function.__name__
        return named

    class Array:
        def __init__(self, shape: tuple[int, ...]) -> None:
            pass

        def __reduce__(self) -> tuple[Any, ...]:
            return numpy1(reconstruct), ()

    class Float64:
        def __init__(self, value: float) -> None:
            pass

        def __reduce__(self) -> tuple[Any, ...]:
            return numpy1(scalar), ()

    buffer = io.BytesIO()
    torch.save({"returns": np.arange(3.0), "best": np.float64(2.5)}, buffer)
    with monkeypatch.context() as patched:
        patched.setattr(np, "ndarray", Array)
        patched.setattr(np, "float64", Float64)
        allowed = data_only.numpy_globals.__wrapped__()
    buffer.seek(0)
    with torch.serialization.safe_globals([*allowed, np.ndarray]):
        state = torch.load(buffer, map_location="cpu", weights_only=True)
    assert state["returns"].tolist() == [0.0, 1.0, 2.0] and state["best"] == 2.5
    assert type(state["returns"]) is np.ndarray and type(state["best"]) is np.float64


def test_where_numpy_has_no_numpy_dtypes_the_same_globals_are_allowed_but_its_dtype_classes(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """``numpy.dtypes`` (a class per dtype, which NumPy 2's arrays are built through) came with NumPy 1.25; a NumPy
    without it is stood in for by taking it away while the list is built (pyproject.toml's NumPy 1.26 has it)."""
    numpy_getattr = np.__getattr__  # NumPy's own, which imports numpy.dtypes on first use

    def without_dtypes(name: str) -> Any:
        if name == "dtypes":
            raise AttributeError(f"module 'numpy' has no attribute {name!r}")
        return numpy_getattr(name)

    def names(found: tuple[Any, ...]) -> set[str]:
        return {f"{g.__module__}.{g.__qualname__}" for g in found}

    with monkeypatch.context() as patched:
        patched.delattr(np, "dtypes")
        patched.setattr(np, "__getattr__", without_dtypes)
        without = names(data_only.numpy_globals.__wrapped__())
    classes = names(tuple(getattr(np.dtypes, name) for name in dir(np.dtypes) if name.endswith("DType")))
    assert classes and names(data_only.numpy_globals.__wrapped__()) == without | classes
    assert not without & classes and {"numpy.ndarray", "numpy.dtype", "builtins.bytes"} <= without


def test_a_global_under_another_module_s_name_is_the_same_function() -> None:
    alias = data_only._alias(divmod, "numpy.core.multiarray")
    assert (alias.__module__, alias.__name__, alias.__qualname__) == ("numpy.core.multiarray", "divmod", "divmod")
    assert alias(17, 5) == divmod(17, 5)


def test_the_probe_says_yes_where_torch_load_works_inside_skip_data(monkeypatch: pytest.MonkeyPatch) -> None:
    """Asked of a stand-in torch whose ``skip_data`` lets ``torch.load`` read (this torch's real one: the sweep's
    test of reading counters without tensors' bytes, tests/test_reliability.py)."""
    entered = []

    @contextlib.contextmanager
    def skip_data() -> Iterator[None]:
        entered.append(True)
        yield

    monkeypatch.setattr(torch.serialization, "skip_data", skip_data)
    assert data_only.skip_data_loads.__wrapped__() is True
    assert entered == [True]
