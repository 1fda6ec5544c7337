"""Files shipped with jaxho: the configs (``configs/*.toml``) and the trained models (``models/<name>/``).

In a source checkout (and an editable install) they are the repository's ``configs/`` and
``models/`` folders. A wheel (``pip install .``) carries the same folders as the package data
``jaxho/_configs`` and ``jaxho/_models`` (``[tool.setuptools.package-dir]`` in ``pyproject.toml``),
so an installed jaxho finds them from any working directory. The default model is 7.8 MB.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from .errors import JaxhoError

_SOURCE_ROOT = Path(__file__).resolve().parents[1]


def _shipped(kind: str) -> Path:
    """The folder of ``kind`` (``"configs"`` or ``"models"``): the installed package data, else the checkout's."""
    try:
        spec = importlib.util.find_spec(f"jaxho._{kind}")
    except ImportError:
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            if Path(loc).is_dir():
                return Path(loc).resolve()
    src = _SOURCE_ROOT / kind
    if src.is_dir():
        return src
    raise JaxhoError(f"jaxho's shipped {kind} are missing: neither the package data jaxho/_{kind} nor {src} "
                     f"exists (reinstall jaxho)")


def config_dir() -> Path:
    """Where the shipped configs are (``default.toml`` among them)."""
    return _shipped("configs")


def default_config() -> Path:
    """The default config file, ``configs/default.toml``."""
    return config_dir() / "default.toml"


def models_dir() -> Path:
    """Where the shipped models are, one folder each."""
    return _shipped("models")


def shipped_models() -> list[str]:
    """The names of the shipped models (``"default"`` among them)."""
    return sorted(p.name for p in models_dir().iterdir() if (p / "meta.json").is_file())


def model_path(name_or_path: str | Path | None = None) -> Path:
    """A model directory: ``None`` is the shipped ``"default"``; a name without a slash that is not
    an existing directory is a shipped model's (``"default"``), else an error listing the shipped
    ones; anything else is a path (its loader says what is missing there)."""
    p = Path("default" if name_or_path is None else name_or_path)
    if p.is_dir() or len(p.parts) != 1:
        return p
    shipped = models_dir() / p.name
    if not shipped.is_dir():
        raise JaxhoError(f"no model {str(p)!r}: not a directory, nor a shipped model (shipped: {shipped_models()})")
    return shipped
