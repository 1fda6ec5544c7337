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


@pytest.mark.slow
def test_an_installed_wheel_finds_its_config_and_model_from_another_directory(tmp_path):
    wheels = tmp_path / "wheels"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(ROOT)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = wheels.glob("jaxho-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "jaxho/_configs/default.toml" in names
    assert "jaxho/_models/default/meta.json" in names
    assert any(n.startswith("jaxho/_models/default/weights/") for n in names)
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code = ("import jaxho, jaxho.resources as r\n"
            "assert jaxho.__file__.startswith(SITE), jaxho.__file__\n"
            "assert str(r.default_config()).startswith(SITE), r.default_config()\n"
            "cfg = jaxho.load_config()\n"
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
