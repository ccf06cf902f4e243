import pytest

from torchcam3d.refine.config import ConfigError, load_config
from torchcam3d.refine.multiview import RefineConfig
from torchcam3d.refine.planar import PlanarConfig


def test_yaml_and_overrides_set_fields(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("iterations: 10\ngrid_resolutions: [4, 8]\ncoarse_to_fine: null\n")
    cfg = load_config(RefineConfig, path, ["seed=3", "lr_pose=[0.01, 0.001]"])
    assert cfg.train.iterations == 10 and cfg.scene.grid_resolutions == (4, 8)
    assert cfg.scene.coarse_to_fine is None and cfg.protocol.seed == 3
    assert cfg.train.lr_pose == (0.01, 0.001)


def test_exponent_floats_without_a_dot_are_floats(tmp_path):
    # PyYAML reads 5e-5 as a string (YAML 1.1); config files, overrides and a run's own
    # config.json (json writes 5e-05) must read it as the float it is
    import json

    import yaml

    from torchcam3d.refine.config import config_to_dict

    cfg = load_config(RefineConfig, None, ["lr_pose=[5e-3, 5e-5]", "lr_scene=[1E-3, .5e-4]",
                                           "noise_std=2e-1", "data=1e5x"])
    assert cfg.train.lr_pose == (0.005, 5e-05) and cfg.train.lr_scene == (0.001, 5e-05)
    assert cfg.protocol.noise_std == 0.2 and cfg.data.data == "1e5x"
    path = tmp_path / "config.json"
    path.write_text(json.dumps(config_to_dict(cfg), indent=2))
    assert "5e-05" in path.read_text()
    assert load_config(RefineConfig, path) == cfg
    assert yaml.safe_load("5e-5") == "5e-5"  # PyYAML's own loader is left as it is


def test_a_run_config_json_with_an_infinite_far_loads_back(tmp_path):
    # json writes float("inf") as Infinity, which PyYAML reads as a string: the forward-facing
    # configs (far: .inf) must still load from their own config.json
    import json
    import math

    from torchcam3d.refine.config import _parse, config_to_dict

    cfg = load_config(RefineConfig, None, ["far=.inf", "forward_facing=true", "near=1.0"])
    path = tmp_path / "config.json"
    path.write_text(json.dumps(config_to_dict(cfg), indent=2))
    assert '"far": Infinity' in path.read_text()
    back = load_config(RefineConfig, path)
    assert back == cfg and math.isinf(back.scene.far)
    inf, minus, nan, *words = _parse("[Infinity, -Infinity, NaN, Infinite, NaNa, infinity]")
    assert inf == math.inf and minus == -math.inf and math.isnan(nan)
    assert words == ["Infinite", "NaNa", "infinity"]  # only JSON's exact spellings


def test_unknown_key_is_an_error_naming_it(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("iterashuns: 10\n")
    with pytest.raises(ConfigError, match="unknown config key 'iterashuns'"):
        load_config(RefineConfig, path)
    with pytest.raises(ConfigError, match="unknown config key 'bogus'"):
        load_config(PlanarConfig, None, ["bogus=1"])


@pytest.mark.parametrize("override, match", [
    ("iterations=1.5", "'train.iterations': expected int"),
    ("train.iterations=true", "'train.iterations': expected int"),
    ("learn_poses=1", "'protocol.learn_poses': expected bool"),
    ("lr_pose=[0.1]", "'train.lr_pose': expected 2 values"),
    ("field=hash", "'scene.field': expected one of"),
    ("data=3", "'data.data': expected str"),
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


def test_nested_sections_flat_and_dotted_keys_load_alike(tmp_path):
    from torchcam3d.refine.config import config_to_dict, replace_config

    flat = tmp_path / "flat.yaml"
    flat.write_text("iterations: 10\nnear: 2.0\nseed: 4\ndata: lego_200\n")
    nested = tmp_path / "nested.yaml"
    nested.write_text("train:\n  iterations: 10\nscene:\n  near: 2.0\nprotocol:\n  seed: 4\n"
                      "data:\n  data: lego_200\n")
    a, b = load_config(RefineConfig, flat), load_config(RefineConfig, nested)
    c = load_config(RefineConfig, None, ["train.iterations=10", "scene.near=2.0", "seed=4",
                                         "data.data=lego_200"])
    assert a == b == c
    assert a == replace_config(RefineConfig(), iterations=10, near=2.0, seed=4, data="lego_200")
    # a run's own config.json (nested) loads back to the same config
    import json

    path = tmp_path / "config.json"
    path.write_text(json.dumps(config_to_dict(a)))
    assert load_config(RefineConfig, path) == a
    assert set(config_to_dict(a)) == {"data", "protocol", "scene", "train", "evaluation", "run"}


def test_section_checks_name_the_section_and_ranges_are_enforced():
    for override, match in [("near=7", "section scene: need 0 < near < far"),
                            ("iterations=0", "section train: iterations must be >= 1"),
                            ("checkpoint_every=0", "section run: "),
                            ("lr_pose=[-1, 0.1]", "learning rates must be > 0"),
                            ("grid_resolutions=[]", "grid_resolutions"),
                            ("coarse_to_fine=[0.6, 0.2]", "coarse_to_fine"),
                            ("background=2", "background must be in"),
                            ("scene.bogus=1", "unknown config key 'scene.bogus'")]:
        with pytest.raises(ConfigError, match=match):
            load_config(RefineConfig, None, [override])


def test_old_flat_checkpoint_configs_are_compared_key_by_key():
    from torchcam3d.refine.config import check_resume_config, config_to_dict, replace_config

    cfg = replace_config(RefineConfig(), seed=5)
    flat = {k: v for section in config_to_dict(cfg).values() for k, v in section.items()}
    check_resume_config(flat, cfg)  # a checkpoint written with flat keys
    with pytest.raises(ConfigError, match=r"protocol.seed \(5 there, 6 now\)"):
        check_resume_config(flat, replace_config(cfg, seed=6))
