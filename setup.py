"""The one thing pyproject.toml cannot say: the top-level configs/ folder is installed as the package data
``cpgplan.configs`` (the default configs, found with importlib.resources by ``cpgplan.config.shipped``,
so ``companion demo`` and ``cpgplan demo`` work from any folder after ``pip install .``). The rest is in
pyproject.toml."""

from setuptools import find_namespace_packages, setup

setup(
    packages=find_namespace_packages(include=["cpgplan*", "companion*"]) + ["cpgplan.configs"],
    package_dir={"cpgplan.configs": "configs"},
    package_data={"cpgplan.configs": ["*.toml"]},
)
