import pytest

from torchcam3d.refine.config import ConfigError, load_config
from torchcam3d.refine.multiview import RefineConfig
from torchcam3d.refine.planar import PlanarConfig


def test_yaml_and_overrides_set_fields(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("iterations: 10\ngrid_resolutions: [4, 8]\ncoarse_to_fine: null\n")
    cfg = load_config(RefineConfig, path, ["seed=3", "lr_pose=[0.01, 0.001]"])
    assert cfg.iterations == 10 and cfg.grid_resolutions == (4, 8)
    assert cfg.coarse_to_fine is None and cfg.seed == 3 and cfg.lr_pose == (0.01, 0.001)


def test_exponent_floats_without_a_dot_are_floats(tmp_path):
    # PyYAML reads 5e-5 as a string (YAML 1.1); config files, overrides and a run's own
    # config.json (json writes 5e-05) must read it as the float it is
    import json

    import yaml

    from torchcam3d.refine.config import config_to_dict

    cfg = load_config(RefineConfig, None, ["lr_pose=[5e-3, 5e-5]", "lr_scene=[1E-3, .5e-4]",
                                           "noise_std=2e-1", "data=1e5x"])
    assert cfg.lr_pose == (0.005, 5e-05) and cfg.lr_scene == (0.001, 5e-05)
    assert cfg.noise_std == 0.2 and cfg.data == "1e5x"
    path = tmp_path / "config.json"
    path.write_text(json.dumps(config_to_dict(cfg), indent=2))
    assert "5e-05" in path.read_text()
    assert load_config(RefineConfig, path) == cfg
    assert yaml.safe_load("5e-5") == "5e-5"  # PyYAML's own loader is left as it is


def test_unknown_key_is_an_error_naming_it(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("iterashuns: 10\n")
    with pytest.raises(ConfigError, match="unknown config key 'iterashuns'"):
        load_config(RefineConfig, path)
    with pytest.raises(ConfigError, match="unknown config key 'bogus'"):
        load_config(PlanarConfig, None, ["bogus=1"])


@pytest.mark.parametrize("override, match", [
    ("iterations=1.5", "'iterations': expected int"),
    ("iterations=true", "'iterations': expected int"),
    ("learn_poses=1", "'learn_poses': expected bool"),
    ("lr_pose=[0.1]", "'lr_pose': expected 2 values"),
    ("field=hash", "'field': expected one of"),
    ("data=3", "'data': expected str"),
])
def test_wrong_types_are_errors_naming_the_key(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config(RefineConfig, None, [override])


def test_malformed_override_and_non_mapping_file(tmp_path):
    with pytest.raises(ConfigError, match="key=value"):
        load_config(RefineConfig, None, ["iterations"])
    path = tmp_path / "c.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(RefineConfig, path)


def test_configs_are_frozen():
    cfg = load_config(PlanarConfig)
    with pytest.raises(AttributeError):
        cfg.seed = 2


def test_shipped_configs_load():
    from pathlib import Path

    from torchcam3d.refine.splat import SplatConfig

    root = Path(__file__).resolve().parents[2] / "configs"
    paths = sorted(root.glob("*.yaml"))
    assert len(paths) >= 10
    for path in paths:  # every shipped config, by the experiment its name says
        cls = (PlanarConfig if "planar" in path.stem else
               SplatConfig if "splat" in path.stem else RefineConfig)
        load_config(cls, path)


def test_fast_lego_yaml_restates_the_defaults_the_demo_runs():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "configs"
    assert load_config(RefineConfig, root / "barf_lego.yaml") == RefineConfig()


def test_check_resume_config_takes_text_or_a_dict_and_skips_unknown_keys():
    import json

    from torchcam3d.refine.config import check_resume_config, config_to_dict

    saved = config_to_dict(PlanarConfig(seed=1, crop=64))
    saved["retired_key"] = 3  # a key of an older version: not compared
    check_resume_config(saved, PlanarConfig(seed=1, crop=64, log_every=7, checkpoint_every=9))
    check_resume_config(json.dumps(saved), PlanarConfig(seed=1, crop=64))
    with pytest.raises(ConfigError, match=r"cannot resume run/c.pt: .* crop \(64 there, 32 now\)"):
        check_resume_config(saved, PlanarConfig(seed=1, crop=32), "run/c.pt")
    with pytest.raises(ConfigError, match=r"coarse_to_fine \(\[0.0, 0.4\] there, None now\)"):
        check_resume_config(json.dumps(saved), PlanarConfig(seed=1, crop=64, coarse_to_fine=None))
