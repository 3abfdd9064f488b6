"""`deltawam demo | train {world,policy} | eval | deploy | bench | pretrain-backbone | probe | info |
data {record,convert-libero}`.

Every option is a field of the command's config dataclass; `--preset NAME` starts from a preset in code (`paper`,
`tiny`). A command's module is imported only when it is the one asked for, so `deltawam --help` stays instant.
"""

import importlib
import sys

from deltatok.commands import parse_command, usage

# command words -> (module, config class, function of the config)
COMMANDS = {
    "demo": ("deltawam.demo", "DemoConfig", "demo"),
    "train world": ("deltawam.train.world", "WorldStageConfig", "train"),
    "train policy": ("deltawam.train.policy", "PolicyStageConfig", "train"),
    "eval": ("deltawam.evaluate", "EvalConfig", "evaluate"),
    "deploy": ("deltawam.deploy", "DeployConfig", "deploy"),
    "bench": ("deltawam.bench", "BenchConfig", "bench"),
    "pretrain-backbone": ("deltawam.backbone", "BackboneStageConfig", "pretrain_backbone"),
    "probe": ("deltawam.probe", "ProbeConfig", "probe"),
    "info": ("deltawam.info", "InfoConfig", "info"),
    "data record": ("deltawam.data.record", "RecordConfig", "record"),
    "data convert-libero": ("deltawam.data.convert_libero", "ConvertConfig", "convert"),
}


def resolve(argv: list[str]) -> dict:
    """The one command `argv` names, imported (longest match first, as `parse_command` matches)."""
    for name in sorted(COMMANDS, key=len, reverse=True):
        if argv[: len(name.split())] == name.split():
            module, config, run = COMMANDS[name]
            module = importlib.import_module(module)
            return {name: (getattr(module, config), getattr(module, run))}
    raise SystemExit(usage("deltawam", COMMANDS))


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    config, run = parse_command("deltawam", resolve(argv), argv)
    run(config)


if __name__ == "__main__":
    main()
