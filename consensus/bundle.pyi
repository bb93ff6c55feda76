"""Type stub of the compiled ``consensus/bundle.pyx`` (see its docstring)."""

import numpy as np
import numpy.typing as npt

def insertion_starts(
    available: npt.NDArray[np.float64],
    robot_task: npt.NDArray[np.float64],
    task_task: npt.NDArray[np.float64],
    earliest: npt.NDArray[np.float64],
    latest: npt.NDArray[np.float64],
    duration: npt.NDArray[np.float64],
    robot: int,
    speed: float,
    path: npt.NDArray[np.int64],
    path_starts: npt.NDArray[np.float64],
    time_eps: float,
    starts: npt.NDArray[np.float64],
    slots: npt.NDArray[np.int64],
) -> None: ...
def best_task(
    bids: npt.NDArray[np.float64],
    known: npt.NDArray[np.int8],
    winning_bids: npt.NDArray[np.float64],
    winners: npt.NDArray[np.int64],
    earliest: npt.NDArray[np.float64],
    robot: int,
    eps: float,
) -> int: ...
