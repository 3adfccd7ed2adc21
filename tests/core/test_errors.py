"""mirefine.core.errors: the exception types, and ConfigError's naming of a settings field."""
import pytest

from mirefine.core.errors import (
    BackendUnavailableError,
    ConfigError,
    InputError,
    MirefineError,
    OutputExists,
)


def test_the_hierarchy_lets_callers_catch_what_they_know():
    assert issubclass(InputError, MirefineError) and issubclass(InputError, ValueError)
    assert issubclass(ConfigError, InputError)
    assert issubclass(BackendUnavailableError, MirefineError) and issubclass(BackendUnavailableError, RuntimeError)


def test_a_config_error_names_the_class_and_the_field_and_keeps_them():
    exc = ConfigError("RefineConfig", "render_size", "must be an integer >= 8, got 7")
    assert str(exc) == "RefineConfig.render_size must be an integer >= 8, got 7"
    assert (exc.config, exc.field, exc.problem) == ("RefineConfig", "render_size", "must be an integer >= 8, got 7")
    with_flag = ConfigError("SynthConfig", "on_top", "must be a share in [0, 1], got 2", flag="--on-top")
    assert str(with_flag) == "SynthConfig.on_top (--on-top) must be a share in [0, 1], got 2"
    with pytest.raises(ValueError, match="render_size"):
        raise exc


def test_an_output_in_the_way_says_how_to_replace_it_in_the_callers_terms():
    exc = OutputExists("output out.csv already exists")
    assert isinstance(exc, InputError)
    assert str(exc) == "output out.csv already exists; pass overwrite=True to replace it"          # Python
    assert exc.for_command_line() == "output out.csv already exists; add --overwrite to replace it"  # the CLI
