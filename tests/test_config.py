import tomllib

import pytest

from jaxho.config import DEFAULT_CONFIG, config_from_dict, load_config
from jaxho.errors import ConfigError, JaxhoError


def test_defaults_hold_the_spec_numbers(cfg):
    assert cfg.nlp.horizon == 40 and cfg.nlp.nu_max == 0.01 and cfg.nlp.delta_c == 1e-4
    assert cfg.uav.mass == 1.659 and cfg.uav.inertia == (0.0348, 0.0459, 0.0977)
    assert cfg.uav.hover_thrust == pytest.approx(1.659 * 9.81 / 4)
    assert (cfg.nlp.w_time, cfg.nlp.w_kappa, cfg.nlp.w_state) == (10.0, 1.0, 1.0)
    assert cfg.ipopt.options()["ipopt.tol"] == 1e-8 and cfg.ipopt.options()["ipopt.linear_solver"] == "mumps"
    assert cfg.surrogate.hidden == 256 and cfg.training.learning_rate == 1e-3
    assert cfg.training.epochs == 60 and cfg.training.mirror_y  # the paper: 200 epochs, no mirror images
    assert cfg.training.batch_size == 64  # the paper's 256 gives 16 updates per epoch and underfits (README)
    assert cfg.nlp.substeps == 1  # the paper's formulation: one RK2 step per interval
    assert cfg.fidelity.substeps == 50 and cfg.fidelity.tolerance == 0.02


def test_unknown_missing_and_inconsistent_keys_are_named():
    raw = tomllib.loads(DEFAULT_CONFIG.read_text())
    bad = {**raw, "nlp": {**raw["nlp"], "horizn": 40}}
    with pytest.raises(ConfigError, match="horizn"):
        config_from_dict(bad)
    missing = {**raw, "uav": {k: v for k, v in raw["uav"].items() if k != "mass"}}
    with pytest.raises(ConfigError, match="mass"):
        config_from_dict(missing)
    with pytest.raises(ConfigError, match="section"):
        config_from_dict({k: v for k, v in raw.items() if k != "ipopt"})
    with pytest.raises(ValueError, match="boundary"):
        config_from_dict({**raw, "nlp": {**raw["nlp"], "boundary": "soft"}})
    with pytest.raises(ValueError, match="dt_min"):
        config_from_dict({**raw, "nlp": {**raw["nlp"], "dt_min": 1.0}})
    with pytest.raises(ConfigError, match="not found"):
        load_config("/nonexistent.toml")
    with pytest.raises(ConfigError, match="horizon"):
        config_from_dict({**raw, "nlp": {**raw["nlp"], "horizon": "forty"}})
    with pytest.raises(ConfigError, match="horizon"):
        config_from_dict({**raw, "nlp": {**raw["nlp"], "horizon": 40.5}})
    with pytest.raises(ConfigError, match="matmul"):
        config_from_dict({**raw, "inference": {**raw["inference"], "matmul": "float16"}})
    assert issubclass(ConfigError, JaxhoError) and issubclass(ConfigError, ValueError)


def test_replace_and_fingerprint(cfg):
    other = cfg.replace(nlp={"delta_c": 0.0})
    assert other.nlp.delta_c == 0.0 and cfg.nlp.delta_c == 1e-4
    assert other.fingerprint() != cfg.fingerprint()
    assert other.fingerprint(("uav", "ugv")) == cfg.fingerprint(("uav", "ugv"))
    assert load_config().fingerprint() == cfg.fingerprint()
    with pytest.raises(ConfigError, match="nope"):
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


def test_each_section_checks_itself_whoever_builds_it(cfg):
    import dataclasses

    from jaxho.config import NLPConfig, UGVParams

    with pytest.raises(ConfigError, match=r"\[nlp\].*dt_min"):
        NLPConfig(**{**dataclasses.asdict(cfg.nlp), "dt_min": 0.6})
    with pytest.raises(ConfigError, match=r"\[ugv\].*force box"):
        UGVParams(**{**dataclasses.asdict(cfg.ugv), "force_min": 30.0})


def test_a_config_file_may_override_part_of_the_defaults(cfg, tmp_path):
    part = tmp_path / "part.toml"
    part.write_text("[nlp]\ndt_max = 0.25\n\n[inference]\nreflections = { ugv = ['x'] }\n\n"
                    "[warm.presets.mine]\nmu_init = 0.01\n")
    got = load_config(part)
    assert got.nlp.dt_max == 0.25 and got.source == str(part)
    assert dict(got.inference.reflections) == {"uav": dict(cfg.inference.reflections)["uav"], "ugv": ("x",)}
    assert got.warm.options("mine") == {"mu_init": 0.01} and got.warm.options("mu3") == cfg.warm.options("mu3")
    # everything it does not name is the default's
    assert got.replace(nlp={"dt_max": cfg.nlp.dt_max}, inference={"reflections": dict(cfg.inference.reflections)},
                       warm={"presets": {k: dict(v) for k, v in cfg.warm.presets}}) == cfg
    part.write_text("[nlp]\ndt_maxx = 0.25\n")
    with pytest.raises(ConfigError, match="dt_maxx"):
        load_config(part)
    part.write_text("[planner]\nx = 1\n")
    with pytest.raises(ConfigError, match="planner"):
        load_config(part)
    part.write_text("[nlp\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(part)
