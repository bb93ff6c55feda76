"""The compiled kernels (``consensus/*.pyx``, Cython), imported in one place.

An installed tree has them (``python3 -m pip install -e .`` builds them in place);
a source tree nobody installed gets one ImportError that says so, instead of a
bare "no module named".
"""

try:
    from consensus import bundle, table1, table_check
except ImportError as exc:
    raise ImportError(
        "consensus's compiled kernels are not built: `python3 -m pip install -e .` "
        "compiles consensus/*.pyx (Cython)"
    ) from exc

__all__ = ["bundle", "table1", "table_check", "KERNELS"]

KERNELS = (bundle, table1, table_check)
"""Every compiled module, for the test that they are built from the current source."""
