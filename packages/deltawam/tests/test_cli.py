"""Every `deltawam` command resolves to its config dataclass and function, and `--help` lists the config's fields."""

import dataclasses

import pytest
from deltawam import cli


@pytest.mark.parametrize("name", sorted(cli.COMMANDS))
def test_command_resolves_to_a_config_and_a_function(name):
    ((config_class, run),) = cli.resolve(name.split()).values()
    assert dataclasses.is_dataclass(config_class), f"{name}: {config_class} is not a dataclass"
    assert callable(run)


@pytest.mark.parametrize("name", sorted(cli.COMMANDS))
def test_help_lists_every_field(name, capsys):
    ((config_class, _),) = cli.resolve(name.split()).values()
    with pytest.raises(SystemExit) as exit_:
        cli.main([*name.split(), "--help"])
    assert exit_.value.code == 0
    shown = capsys.readouterr().out
    for field in dataclasses.fields(config_class):
        assert field.name.replace("_", "-") in shown, f"{name} --help does not show --{field.name}"


def test_unknown_command_says_what_exists():
    with pytest.raises(SystemExit) as exit_:
        cli.main(["fly"])
    assert "train policy" in str(exit_.value.code)
