"""RefineConfig (mirefine.refine.config): every bad value is refused with the field named, as a
ConfigError that a front end can re-label."""
import pytest

from mirefine.core.errors import ConfigError, InputError
from mirefine.refine.config import RefineConfig


def test_defaults_are_the_papers_where_it_gives_them():
    cfg = RefineConfig()
    assert (cfg.iterations, cfg.render_size, cfg.faces, cfg.scale_factor) == (50, 128, 1000, 2.0)
    assert cfg.backend == "mitsuba"


@pytest.mark.parametrize("change, field, message", [
    (dict(lr_rotation=0.0), "lr_rotation", "RefineConfig.lr_rotation must be > 0"),
    (dict(lr_translation=float("nan")), "lr_translation", "RefineConfig.lr_translation must be > 0"),
    (dict(iterations=-1), "iterations", "RefineConfig.iterations must be an integer >= 0, got -1"),
    (dict(iterations=2.5), "iterations", "RefineConfig.iterations must be an integer >= 0"),
    (dict(render_size=7), "render_size", "RefineConfig.render_size must be an integer >= 8, got 7"),
    (dict(backend="opengl"), "backend", "RefineConfig.backend must be one of"),
])
def test_bad_settings_name_the_field(change, field, message):
    with pytest.raises(InputError, match=message) as info:
        RefineConfig(**change)
    assert isinstance(info.value, ConfigError) and (info.value.config, info.value.field) == ("RefineConfig", field)


def test_zero_iterations_is_a_start_only_run():
    assert RefineConfig(iterations=0).iterations == 0


def test_loss_and_image_settings_are_checked():
    from mirefine.refine.config import LOSSES, ImageTermsConfig

    assert LOSSES == ("nocs", "image", "nocs+image", "auto", "consensus") and RefineConfig().loss == "nocs"
    with pytest.raises(ConfigError, match=r"RefineConfig.loss must be one of .*'auto'.*got 'pixels'"):
        RefineConfig(loss="pixels")
    with pytest.raises(ConfigError, match=r"RefineConfig.image_weight must be >= 0, got -1"):
        RefineConfig(image_weight=-1)
    for field, value in (("consensus", "median"), ("fusion", "max"), ("judge", "vote")):
        with pytest.raises(ConfigError, match=rf"ImageTermsConfig.{field} must be one of .*got '{value}'"):
            ImageTermsConfig(**{field: value})
    with pytest.raises(ConfigError, match=r"ImageTermsConfig.prior_weight must be >= 0, got -1"):
        ImageTermsConfig(prior_weight=-1)
    with pytest.raises(ConfigError, match=r"ImageTermsConfig.rim_points must be an integer >= 1, got 0"):
        ImageTermsConfig(rim_points=0)
    with pytest.raises(ConfigError, match=r"ImageTermsConfig.edge_weight edge_weight \+ region_weight must be > 0"):
        ImageTermsConfig(edge_weight=0, region_weight=0)
    with pytest.raises(ConfigError, match=r"ImageTermsConfig.crop_margin must be > 0, got nan"):
        ImageTermsConfig(crop_margin=float("nan"))
