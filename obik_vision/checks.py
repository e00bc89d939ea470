"""Validation at public boundaries: one helper, raising the package's :class:`ShapeError`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from obik_vision.errors import ShapeError


def check_array(
    name: str,
    value: npt.ArrayLike,
    shape: Sequence[int | None],
    dtype: npt.DTypeLike | None = None,
) -> np.ndarray:
    """Coerce ``value`` to an array and check its shape.

    Parameters
    ----------
    name : str
        What the array is, for the message (for example ``"tracks.npz: positions"``).
    value : array_like
        The input.
    shape : sequence of int or None
        Expected shape; ``None`` matches any length on that axis.
    dtype : dtype, optional
        Cast to this dtype (``np.asarray(value, dtype)``) before the check.

    Returns
    -------
    numpy.ndarray
        The coerced array (a view where no cast was needed).

    Raises
    ------
    ShapeError
        With the expected and the actual shape.
    """
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name}: cannot be read as an array of {np.dtype(dtype)}: {exc}") from exc
    expected = tuple(shape)
    ok = arr.ndim == len(expected) and all(e is None or e == a for e, a in zip(expected, arr.shape))
    if not ok:
        want = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        raise ShapeError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr
