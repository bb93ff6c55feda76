"""Type stub of the compiled ``consensus/table_check.pyx`` (see its docstring)."""

from typing import Any

def valid_fields(sender: Any, bids: Any, winners: Any, stamps: Any) -> bool: ...
