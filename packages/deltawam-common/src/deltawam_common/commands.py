"""The command-line shape every package of the project shares: `PROG COMMAND [--preset NAME] [--FIELD VALUE ...]`,
where each command is a config dataclass and every option one of its fields (parsed by tyro). A command fails as every
command of the project does (`deltawam_common.cli`): one line, exit 2 for bad usage, 1 at run time."""

import importlib
import sys
from collections.abc import Callable
from typing import Any

import tyro

from deltawam_common.cli import UsageError, run_cli

Commands = dict[str, tuple[type, Callable[[Any], Any]]]  # "train pretrain" -> (config class, function of the config)
# "train pretrain" -> (config module, config class, "module:function"): the config's module is torch-free and imported
# when the command is named (its --help needs nothing more); the function's module only when the command runs.
Lazy = dict[str, tuple[str, str, str]]


def usage(prog: str, commands: Commands | Lazy) -> str:
    return f"usage: {prog} {{{', '.join(commands)}}} [--preset NAME] [--FIELD VALUE ...]   ({prog} COMMAND --help)"


def no_command(prog: str, commands: Commands | Lazy, argv: list[str]):
    """`argv` names no command: the usage of the commands its first word begins (a group, `train` or `data`), else
    of all; printed when that is all it holds or asks for help (exit 0), else refused (exit 2)."""
    group = {n: c for n, c in commands.items() if argv[:1] == n.split()[:1] and len(n.split()) > 1}
    shown, rest = (group, argv[1:]) if group else (commands, argv)
    if rest in ([], ["-h"], ["--help"]):
        print(usage(prog, shown))
        raise SystemExit(0)
    raise UsageError(usage(prog, shown))


def pop_preset(args: list[str]) -> tuple[str | None, list[str]]:
    for i, arg in enumerate(args):
        if arg == "--preset" and i + 1 < len(args):
            return args[i + 1], args[:i] + args[i + 2 :]
        if arg.startswith("--preset="):
            return arg.split("=", 1)[1], args[:i] + args[i + 1 :]
    return None, args


def parse_command(prog: str, commands: Commands, argv: list[str]) -> tuple[Any, Callable[[Any], Any]]:
    """The config of the command named at the start of `argv` (commands may be several words), starting from
    `--preset` (a classmethod of the config: `paper` or `tiny`), else from `paper` where the config has one. A config
    with other presets names them in a `PRESETS` class variable, the default first."""
    words = {name: name.split() for name in commands}
    name = next((n for n in sorted(commands, key=len, reverse=True) if argv[: len(words[n])] == words[n]), None)
    if name is None:
        no_command(prog, commands, argv)
    config_class, run = commands[name]
    preset, rest = pop_preset(argv[len(words[name]) :])
    declared = getattr(config_class, "PRESETS", None)
    presets = [p for p in declared or ("paper", "tiny") if callable(getattr(config_class, p, None))]
    if preset is not None and preset not in presets:
        raise UsageError(f"{name}: unknown preset '{preset}'; presets: {presets or 'none'}")
    start = preset or (presets[0] if declared else "paper" if "paper" in presets else None)
    default = {"default": getattr(config_class, start)()} if start else {}  # else tyro asks for required fields
    with _refusals_as_usage_errors():
        return tyro.cli(config_class, args=rest, prog=f"{prog} {name}", **default), run


def _refusals_as_usage_errors():
    """A config's own refusal (`__post_init__` raising ValueError) as the one-line UsageError every command prints,
    not tyro's four-line box. tyro's hook for this lives in its `_errors` module; without it, the box."""
    from contextlib import nullcontext

    on_parse_error = getattr(getattr(tyro, "_errors", None), "on_parse_error", None)
    if on_parse_error is None:
        return nullcontext()

    def refuse(event) -> None:
        if type(event).__name__ == "InstantiationFailure":
            raise UsageError(event.message)

    return on_parse_error(refuse)


def resolve(prog: str, commands: Lazy, argv: list[str]) -> Commands:
    """The one command `argv` names (longest match first, as `parse_command` matches), with its config class imported
    and its function imported when called: a command's heavy imports (torch, transformers) happen only when it runs,
    so that `PROG --help` and `PROG COMMAND --help` are instant."""
    for name in sorted(commands, key=len, reverse=True):
        if argv[: len(name.split())] == name.split():
            module, config, target = commands[name]
            return {name: (getattr(importlib.import_module(module), config), deferred(target))}
    no_command(prog, commands, argv)


def deferred(target: str) -> Callable[[Any], Any]:
    """The function named `module:function`, imported at its first call."""
    module, _, function = target.partition(":")
    if not module or not function:
        raise ValueError(f"a command's function is named 'module:function', got {target!r}")

    def run(config: Any) -> Any:
        return getattr(importlib.import_module(module), function)(config)

    return run


def parse_lazy(prog: str, commands: Lazy, argv: list[str]) -> tuple[Any, Callable[[Any], Any]]:
    return parse_command(prog, resolve(prog, commands, argv), argv)


def run_command(prog: str, commands: Lazy, argv: list[str] | None = None) -> int:
    """Parse `argv` into one of `commands` and run it, failing as every command of the project does."""

    def parse(args: list[str]) -> Callable[[], Any]:
        config, run = parse_lazy(prog, commands, args)
        return lambda: run(config)

    return run_cli(prog, parse, sys.argv[1:] if argv is None else argv)
