"""Packages for setuptools (the metadata is in pyproject.toml).

The built-in sketches, presets, shaders and assets stay in the repository's top-level
folders; the wheel carries them as ``isoflow/_builtin/<folder>`` (package data found
through ``isoflow.resources``). An editable install and a checkout on PYTHONPATH use
the top-level folders themselves.
"""
from setuptools import find_packages, setup

DATA = ("sketches", "presets", "shaders", "assets")
FILES = ["*.toml", "*.obj", "*.stl", "*.ply", "*.off", "*.npy", "*.png", "*.jpg", "*.md", "*.txt"]

setup(
    packages=find_packages(include=["isoflow", "isoflow.*"]) + [f"isoflow._builtin.{d}" for d in DATA],
    package_dir={f"isoflow._builtin.{d}": d for d in DATA},
    package_data={f"isoflow._builtin.{d}": FILES for d in DATA},
)
