"""A wheel carries the shipped configs and models, and an installed jaxho finds them from any directory."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from jaxho.errors import JaxhoError

ROOT = Path(__file__).resolve().parents[1]


def test_resources_are_the_checkout_folders_here():
    from jaxho import resources

    assert resources.default_config() == ROOT / "configs" / "default.toml"
    assert "default" in resources.shipped_models()
    assert resources.model_path() == ROOT / "models" / "default"
    assert resources.model_path("default") == ROOT / "models" / "default"
    assert resources.model_path("runs/x/model") == Path("runs/x/model")  # a path stays a path
    with pytest.raises(JaxhoError, match="no model 'nonesuch'.*default"):
        resources.model_path("nonesuch")  # a bare name is a shipped model's or an error that lists them


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """The wheel ``pip install .`` builds from this checkout."""
    wheels = tmp_path_factory.mktemp("wheels")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(ROOT)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    (path,) = wheels.glob("jaxho-*.whl")
    return path


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory):
    """The wheel installed into a folder of its own (``PYTHONPATH``), as ``pip install .`` would."""
    site = tmp_path_factory.mktemp("site")
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    return site


def _shipped_files() -> list[str]:
    """Every module of the source tree and every shipped config and model file, as the wheel must name them."""
    names = [p.relative_to(ROOT).as_posix() for p in (ROOT / "jaxho").rglob("*.py") if "__pycache__" not in p.parts]
    names += [f"jaxho/_configs/{p.name}" for p in (ROOT / "configs").glob("*.toml")]
    names += [f"jaxho/_models/{p.relative_to(ROOT / 'models').as_posix()}" for p in (ROOT / "models").rglob("*") if p.is_file()]
    return names


@pytest.mark.slow
def test_the_wheel_carries_every_module_config_and_model_of_the_checkout(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = sorted(set(_shipped_files()) - names)
    assert not missing, f"not in the wheel: {missing[:10]}"
    assert {"jaxho/formulation/__init__.py", "jaxho/_configs/default.toml", "jaxho/_configs/per-node.toml",
            "jaxho/_models/default/meta.json", "jaxho/_models/per-node/meta.json"} <= names
    assert not [n for n in names if n.startswith(("tests/", "benchmarks/", "notebooks/"))]


@pytest.mark.slow
def test_every_module_of_the_installed_wheel_imports_from_another_directory(installed, tmp_path):
    code = ("import importlib, pkgutil, jaxho\n"
            "assert jaxho.__file__.startswith(SITE), jaxho.__file__\n"
            "names = [m.name for m in pkgutil.walk_packages(jaxho.__path__, 'jaxho.')]\n"
            "for name in names:\n"
            "    mod = importlib.import_module(name)\n"
            "    assert mod.__file__.startswith(SITE), (name, mod.__file__)\n"
            "print(' '.join(sorted(names)))\n").replace("SITE", repr(str(installed)))
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(installed)},
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    imported = set(r.stdout.split())
    source = {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
              for p in (ROOT / "jaxho").rglob("*.py") if "__pycache__" not in p.parts} - {"jaxho"}
    assert source <= imported, sorted(source - imported)


@pytest.mark.slow
def test_an_installed_wheel_finds_its_config_and_model_from_another_directory(installed, tmp_path):
    site = installed
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code = ("import jaxho, jaxho.resources as r\n"
            "assert jaxho.__file__.startswith(SITE), jaxho.__file__\n"
            "assert str(r.default_config()).startswith(SITE), r.default_config()\n"
            "cfg = jaxho.load_config()\n"
            "assert jaxho.load_config('per-node').nlp.mesh == 'per-node' and cfg.nlp.mesh == 'phases'\n"
            "sur = jaxho.Surrogate.load()\n"
            "assert str(sur.path).startswith(SITE), sur.path\n"
            "p = sur.predict(jaxho.sample_tasks(2, seed=0))\n"
            "assert p.x_uav.shape == (2, cfg.nlp.horizon + 1, 12)\n"
            "print('ok')\n").replace("SITE", repr(str(site)))
    env = {**os.environ, "PYTHONPATH": str(site)}
    r = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-3000:]
    r = subprocess.run([sys.executable, "-m", "jaxho.cli", "--version"], cwd=elsewhere, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("jaxho "), r.stderr
