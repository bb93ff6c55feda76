"""Type stub of the compiled ``consensus/table1.pyx`` (see its docstring)."""

import numpy as np
import numpy.typing as npt

def merge(
    receiver: int,
    sender: int,
    winners: npt.NDArray[np.int64],
    bids: npt.NDArray[np.float64],
    stamps: npt.NDArray[np.float64],
    known: npt.NDArray[np.int8],
    closed: npt.NDArray[np.int8],
    msg_winners: tuple[int, ...],
    msg_bids: tuple[float, ...],
    msg_stamps: tuple[float, ...],
    effect: npt.NDArray[np.int8],
    eps: float,
    unless_equal: bool,
    floats_only: bool,
) -> int: ...
