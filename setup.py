"""Build the compiled kernels (``consensus/*.pyx``); everything else is in pyproject.toml."""

from Cython.Build import cythonize
from setuptools import setup

setup(ext_modules=cythonize("consensus/*.pyx", language_level=3))
