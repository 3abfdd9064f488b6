"""`deltawam demo | train {world,policy} | eval [merge] | deploy | serve | bench [peers|batch] | gpu-check |
pretrain-backbone | probe | info | data {record,convert-libero,bench}`.

Every option is a field of the command's config dataclass; `--preset NAME` starts from a preset in code (`paper`,
`tiny`). The configs are torch-free (`deltawam.configs` and the commands' own config modules) and a command's
module is imported only when it runs, so `deltawam --help` and `deltawam COMMAND --help` answer at once.
"""

import sys

from deltawam_common.commands import parse_lazy, run_command
from deltawam_common.commands import resolve as resolve_command

COMMANDS = {  # command words -> (config module, config class, "module:function" run with the config)
    "demo": ("deltawam.demo.config", "DemoConfig", "deltawam.demo.run:demo"),
    "train world": ("deltawam.configs", "WorldStageConfig", "deltawam.train.world:train"),
    "train policy": ("deltawam.configs", "PolicyStageConfig", "deltawam.train.policy:train"),
    "eval": ("deltawam.evaluate", "EvalConfig", "deltawam.evaluate:evaluate"),
    "eval merge": ("deltawam.evaluate", "MergeConfig", "deltawam.evaluate:merge"),
    "deploy": ("deltawam.deploy", "DeployConfig", "deltawam.deploy:deploy"),
    "serve": ("deltawam.configs", "ServeConfig", "deltawam.serving.serve:serve"),
    "bench": ("deltawam.configs", "BenchConfig", "deltawam.bench:bench"),
    "bench peers": ("deltawam.configs", "PeersConfig", "deltawam.bench.peers:peers"),
    "bench batch": ("deltawam.configs", "BatchBenchConfig", "deltawam.bench.batch:bench"),
    "gpu-check": ("deltawam.gpu_check", "GpuCheckConfig", "deltawam.gpu_check:gpu_check"),
    "pretrain-backbone": ("deltawam.configs", "BackboneStageConfig", "deltawam.backbone:pretrain_backbone"),
    "probe": ("deltawam.configs", "ProbeConfig", "deltawam.probe:probe"),
    "info": ("deltawam.configs", "InfoConfig", "deltawam.info:info"),
    "data record": ("deltawam.data.record", "RecordConfig", "deltawam.data.record:record"),
    "data convert-libero": ("deltawam.data.convert_libero", "ConvertConfig", "deltawam.data.convert_libero:convert"),
    "data bench": ("deltawam.configs", "DataBenchConfig", "deltawam.data.bench:bench"),
}


def parse(argv: list[str]):
    return parse_lazy("deltawam", COMMANDS, argv)


def resolve(argv: list[str]) -> dict:
    return resolve_command("deltawam", COMMANDS, argv)


def main(argv: list[str] | None = None) -> int:
    return run_command("deltawam", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
