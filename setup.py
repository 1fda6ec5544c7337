"""Which packages the wheel carries: the rest of the build is ``pyproject.toml``'s.

The code packages are found (every folder under ``jaxho/`` with an ``__init__.py``), so a new
subpackage ships without a line here. The shipped configs and models are the repository's top-level
``configs/`` and ``models/``, carried in the wheel as the package data ``jaxho/_configs`` and
``jaxho/_models`` (``jaxho.resources`` finds either); every file under them ships.
``tests/test_wheel.py`` builds the wheel and checks it against the source tree.
"""

from setuptools import find_packages, setup

DATA = {"jaxho._configs": "configs", "jaxho._models": "models"}

setup(
    packages=find_packages(include=["jaxho", "jaxho.*"]) + list(DATA),
    package_dir=DATA,
    package_data={"jaxho._configs": ["*.toml"], "jaxho._models": ["**/*"]},
)
