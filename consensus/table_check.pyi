"""Type stub of the compiled ``consensus/table_check.pyx`` (see its docstring)."""

from typing import Any

import numpy as np
import numpy.typing as npt

def valid_fields(sender: Any, bids: Any, winners: Any, stamps: Any) -> bool: ...
def tuples_of(
    sender: Any,
    bids: npt.NDArray[np.float64],
    winners: npt.NDArray[np.int64],
    stamps: npt.NDArray[np.float64],
) -> tuple[tuple[float, ...], tuple[int, ...], tuple[float, ...]] | None: ...
