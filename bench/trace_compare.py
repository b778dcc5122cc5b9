"""Save a trace's arrays and compare them with an earlier trace, exactly.

The one comparison of ``bench/navstep_trace.py`` and ``bench/sitl_sensor_trace.py``:
identical means the same names, shapes and values (``rtol = 0``, NaN equal to NaN).
"""

from __future__ import annotations

import numpy as np


def save_and_compare(arrays: dict[str, np.ndarray], out: str, compare: str | None) -> int:
    """Write ``arrays`` to ``out`` (.npz); with ``compare``, 0 if identical to it, else 1."""
    np.savez(out, **arrays)  # type: ignore[arg-type]
    if compare is None:
        return 0
    ref = np.load(compare)
    bad = sorted(set(ref.files) ^ set(arrays))
    for name in sorted(set(ref.files) & set(arrays)):
        if ref[name].shape != arrays[name].shape or not np.array_equal(
            ref[name], arrays[name], equal_nan=True
        ):
            bad.append(name)
    print("identical" if not bad else f"DIFFERENT: {', '.join(bad)}")
    return 1 if bad else 0
