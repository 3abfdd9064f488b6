"""Every `deltawam` command resolves to its config dataclass and function, and `--help` lists the config's fields."""

import dataclasses
import importlib

import pytest
from deltawam import cli


@pytest.mark.parametrize("name", sorted(cli.COMMANDS))
def test_command_resolves_to_a_config_and_a_function(name):
    ((config_class, run),) = cli.resolve(name.split()).values()
    assert dataclasses.is_dataclass(config_class), f"{name}: {config_class} is not a dataclass"
    module, function = cli.COMMANDS[name][2].split(":")
    assert callable(run) and callable(getattr(importlib.import_module(module), function))


@pytest.mark.parametrize("name", sorted(cli.COMMANDS))
def test_help_lists_every_field(name, capsys):
    ((config_class, _),) = cli.resolve(name.split()).values()
    with pytest.raises(SystemExit) as exit_:
        cli.main([*name.split(), "--help"])
    assert exit_.value.code == 0
    shown = capsys.readouterr().out
    for field in dataclasses.fields(config_class):
        assert field.name.replace("_", "-") in shown, f"{name} --help does not show --{field.name}"


def test_unknown_command_says_what_exists(capsys):
    assert cli.main(["fly"]) == 2
    err = capsys.readouterr().err
    assert "train policy" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv, option", [
    (["eval", "--max-steps", "0"], "--max-steps"), (["eval", "--trials", "0"], "--trials"),
    (["eval", "--workers", "-1"], "--workers"), (["data", "record", "--episodes", "0"], "--episodes"),
    (["data", "record", "--noise", "-0.1"], "--noise"),
    (["deploy", "--hz", "0"], "--hz"), (["deploy", "--state-hz", "0"], "--state-hz"),
    (["deploy", "--duration-s", "-1"], "--duration-s"), (["demo", "--policy-cooldown", "2"], "policy_cooldown"),
])  # fmt: skip
def test_zero_and_negative_counts_are_refused_before_anything_runs(argv, option, capsys):
    assert cli.main(argv) == 2  # bad usage, said by the config's own check
    err = capsys.readouterr().err
    assert option in err and err.startswith("deltawam: ") and len(err.strip().splitlines()) == 1, err
