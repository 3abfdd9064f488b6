"""`deltawam demo | train {world,policy} | eval [merge] | deploy | bench | gpu-check | pretrain-backbone | probe |
info | data {record,convert-libero}`.

Every option is a field of the command's config dataclass; `--preset NAME` starts from a preset in code (`paper`,
`tiny`). A command's module is imported only when it is the one asked for, so `deltawam --help` stays instant.
"""

import sys

from deltawam_common.commands import parse_lazy, run_command
from deltawam_common.commands import resolve as resolve_command

# command words -> (module, config class, function of the config)
COMMANDS = {
    "demo": ("deltawam.demo", "DemoConfig", "demo"),
    "train world": ("deltawam.train.world", "WorldStageConfig", "train"),
    "train policy": ("deltawam.train.policy", "PolicyStageConfig", "train"),
    "eval": ("deltawam.evaluate", "EvalConfig", "evaluate"),
    "eval merge": ("deltawam.evaluate", "MergeConfig", "merge"),
    "deploy": ("deltawam.deploy", "DeployConfig", "deploy"),
    "bench": ("deltawam.bench", "BenchConfig", "bench"),
    "gpu-check": ("deltawam.gpu_check", "GpuCheckConfig", "gpu_check"),
    "pretrain-backbone": ("deltawam.backbone", "BackboneStageConfig", "pretrain_backbone"),
    "probe": ("deltawam.probe", "ProbeConfig", "probe"),
    "info": ("deltawam.info", "InfoConfig", "info"),
    "data record": ("deltawam.data.record", "RecordConfig", "record"),
    "data convert-libero": ("deltawam.data.convert_libero", "ConvertConfig", "convert"),
}


def parse(argv: list[str]):
    return parse_lazy("deltawam", COMMANDS, argv)


def resolve(argv: list[str]) -> dict:
    return resolve_command("deltawam", COMMANDS, argv)


def main(argv: list[str] | None = None) -> int:
    return run_command("deltawam", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
