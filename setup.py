"""Build the compiled kernel (``consensus/table1.pyx``); everything else is in pyproject.toml."""

from Cython.Build import cythonize
from setuptools import setup

setup(ext_modules=cythonize(["consensus/table1.pyx"], language_level=3))
