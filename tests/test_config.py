import tomllib

import pytest

from jaxho.config import DEFAULT_CONFIG, config_from_dict, load_config


def test_defaults_hold_the_spec_numbers(cfg):
    assert cfg.nlp.horizon == 40 and cfg.nlp.nu_max == 0.01 and cfg.nlp.delta_c == 1e-4
    assert cfg.uav.mass == 1.659 and cfg.uav.inertia == (0.0348, 0.0459, 0.0977)
    assert cfg.uav.hover_thrust == pytest.approx(1.659 * 9.81 / 4)
    assert (cfg.nlp.w_time, cfg.nlp.w_kappa, cfg.nlp.w_state) == (10.0, 1.0, 1.0)
    assert cfg.ipopt.options()["ipopt.tol"] == 1e-8 and cfg.ipopt.options()["ipopt.linear_solver"] == "mumps"
    assert cfg.training.batch_size == 256 and cfg.surrogate.hidden == 256 and cfg.training.epochs == 200


def test_unknown_missing_and_inconsistent_keys_are_named():
    raw = tomllib.loads(DEFAULT_CONFIG.read_text())
    bad = {**raw, "nlp": {**raw["nlp"], "horizn": 40}}
    with pytest.raises(KeyError, match="horizn"):
        config_from_dict(bad)
    missing = {**raw, "uav": {k: v for k, v in raw["uav"].items() if k != "mass"}}
    with pytest.raises(KeyError, match="mass"):
        config_from_dict(missing)
    with pytest.raises(KeyError, match="section"):
        config_from_dict({k: v for k, v in raw.items() if k != "ipopt"})
    with pytest.raises(ValueError, match="boundary"):
        config_from_dict({**raw, "nlp": {**raw["nlp"], "boundary": "soft"}})
    with pytest.raises(ValueError, match="dt_min"):
        config_from_dict({**raw, "nlp": {**raw["nlp"], "dt_min": 1.0}})
    with pytest.raises(FileNotFoundError):
        load_config("/nonexistent.toml")


def test_replace_and_fingerprint(cfg):
    other = cfg.replace(nlp={"delta_c": 0.0})
    assert other.nlp.delta_c == 0.0 and cfg.nlp.delta_c == 1e-4
    assert other.fingerprint() != cfg.fingerprint()
    assert other.fingerprint(("uav", "ugv")) == cfg.fingerprint(("uav", "ugv"))
    assert load_config().fingerprint() == cfg.fingerprint()
    with pytest.raises(KeyError):
        cfg.replace(nope={"a": 1})
