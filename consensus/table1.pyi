"""Type stub of the compiled ``consensus/table1.pyx`` (see its docstring)."""

import numpy as np
import numpy.typing as npt

class Sent:
    sender: int
    exact: bool
    n_tasks: int
    n_robots: int
    def __init__(
        self,
        sender: int,
        winners: tuple[int, ...],
        bids: tuple[float, ...],
        stamps: tuple[float, ...],
    ) -> None: ...

class Board:
    def __init__(self, effect: npt.NDArray[np.int8], eps: float) -> None: ...
    def take(
        self,
        winners: npt.NDArray[np.int64],
        bids: npt.NDArray[np.float64],
        stamps: npt.NDArray[np.float64],
        known: npt.NDArray[np.bool_],
        closed: npt.NDArray[np.bool_],
        heard_at: npt.NDArray[np.float64] | None = None,
        suspected: npt.NDArray[np.bool_] | None = None,
    ) -> None: ...
    def merge(self, receiver: int, sent: Sent) -> int: ...
    def begin(self) -> None: ...
    def step(self, receiver: int, sent: Sent, now: float) -> int: ...
    def before(self) -> tuple[bytes, bytes]: ...
