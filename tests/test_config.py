import tomllib

import pytest

from jaxho.config import DEFAULT_CONFIG, config_from_dict, load_config


def test_defaults_hold_the_spec_numbers(cfg):
    assert cfg.nlp.horizon == 40 and cfg.nlp.nu_max == 0.01 and cfg.nlp.delta_c == 1e-4
    assert cfg.uav.mass == 1.659 and cfg.uav.inertia == (0.0348, 0.0459, 0.0977)
    assert cfg.uav.hover_thrust == pytest.approx(1.659 * 9.81 / 4)
    assert (cfg.nlp.w_time, cfg.nlp.w_kappa, cfg.nlp.w_state) == (10.0, 1.0, 1.0)
    assert cfg.ipopt.options()["ipopt.tol"] == 1e-8 and cfg.ipopt.options()["ipopt.linear_solver"] == "mumps"
    assert cfg.surrogate.hidden == 256 and cfg.training.learning_rate == 1e-3
    assert cfg.training.epochs == 60 and cfg.training.mirror_y  # the paper: 200 epochs, no mirror images
    assert cfg.training.batch_size == 64  # the paper's 256 gives 16 updates per epoch and underfits (README)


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


def test_warm_presets_are_named_checked_and_hashable(cfg):
    assert cfg.warm.options("cold") == {}
    assert cfg.warm.preset in dict(cfg.warm.presets) and cfg.warm.dual_preset in dict(cfg.warm.presets)
    assert any("warm_start_init_point" in dict(o) for _, o in cfg.warm.presets)
    hash(cfg)  # the config keys jitted caches
    with pytest.raises(KeyError, match="nonesuch"):
        cfg.warm.options("nonesuch")
    with pytest.raises(ValueError, match="preset"):
        cfg.replace(warm={"preset": "nonesuch"})
    raw = tomllib.loads(DEFAULT_CONFIG.read_text())
    with pytest.raises(ValueError, match="cold"):
        config_from_dict({**raw, "warm": {**raw["warm"], "presets": {**raw["warm"]["presets"], "cold": {"mu_init": 1e-3}}}})
    other = cfg.replace(warm={"presets": {**{k: dict(v) for k, v in cfg.warm.presets}, "mine": {"mu_init": 0.5}},
                              "preset": "mine"})
    assert other.warm.options("mine") == {"mu_init": 0.5} and other.fingerprint() != cfg.fingerprint()


def test_stored_configs_take_runtime_sections_from_the_defaults(cfg):
    from jaxho.config import config_from_stored

    old = cfg.to_dict()
    old["warm"] = {"fallback_cold": False}  # as written by an older jaxho
    old["nlp"] = {**old["nlp"], "delta_c": 0.0}
    got = config_from_stored(old)
    assert got.warm == cfg.warm and got.nlp.delta_c == 0.0
