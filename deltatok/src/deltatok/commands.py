"""The command-line shape every package of the project shares: `PROG COMMAND [--preset NAME] [--FIELD VALUE ...]`,
where each command is a config dataclass and every option one of its fields (parsed by tyro)."""

from collections.abc import Callable
from typing import Any

import tyro

Commands = dict[str, tuple[type, Callable[[Any], Any]]]  # "train pretrain" -> (config class, function of the config)


def usage(prog: str, commands: Commands) -> str:
    return f"usage: {prog} {{{', '.join(commands)}}} [--preset NAME] [--FIELD VALUE ...]   ({prog} COMMAND --help)"


def pop_preset(args: list[str]) -> tuple[str | None, list[str]]:
    for i, arg in enumerate(args):
        if arg == "--preset" and i + 1 < len(args):
            return args[i + 1], args[:i] + args[i + 2 :]
        if arg.startswith("--preset="):
            return arg.split("=", 1)[1], args[:i] + args[i + 1 :]
    return None, args


def parse_command(prog: str, commands: Commands, argv: list[str]) -> tuple[Any, Callable[[Any], Any]]:
    """The config of the command named at the start of `argv` (commands may be several words), starting from
    `--preset` (a classmethod of the config: `paper`, `tiny`), else from `paper` where the config has one."""
    words = {name: name.split() for name in commands}
    name = next((n for n in sorted(commands, key=len, reverse=True) if argv[: len(words[n])] == words[n]), None)
    if name is None:
        raise SystemExit(usage(prog, commands))
    config_class, run = commands[name]
    preset, rest = pop_preset(argv[len(words[name]) :])
    presets = [p for p in ("paper", "tiny") if callable(getattr(config_class, p, None))]
    if preset is not None and preset not in presets:
        raise SystemExit(f"{prog} {name}: unknown preset '{preset}'; presets: {presets or 'none'}")
    start = preset or ("paper" if "paper" in presets else None)
    default = {"default": getattr(config_class, start)()} if start else {}  # else tyro asks for required fields
    return tyro.cli(config_class, args=rest, prog=f"{prog} {name}", **default), run
