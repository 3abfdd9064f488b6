"""``action-dit bench | info``: the cost of one chunk (speed, FLOPs, memory) and a configuration's parameter counts.
Every option is a field of the command's config dataclass (``action_dit.configuration_bench``); ``--preset tiny``
starts from the toy size instead of the paper's."""

import sys

from deltawam_common.commands import parse_lazy, run_command

from . import __version__

COMMANDS = {  # command words -> (config module, config class, "module:function" run with the config)
    "bench": ("action_dit.configuration_bench", "BenchConfig", "action_dit.bench:run_bench"),
    "info": ("action_dit.configuration_bench", "InfoConfig", "action_dit.cli:info"),
}


def info(config) -> None:
    from .modeling_action_dit import ActionDiT

    cfg = config.model
    if config.json:
        print(cfg.to_json())
        return
    counts = ActionDiT(cfg, initialize=False).num_parameters_by_part()
    print(f"{cfg.depth} blocks x {cfg.width}, {cfg.num_heads} heads, H = {cfg.horizon}, A = {cfg.action_dim}")
    print("memory parts: " + ", ".join(f"{p.name} ({p.dim}-d{'' if p.required else ', optional'})" for p in cfg.memory))
    width = max(len(k) for k in counts)
    for key, n in counts.items():
        print(f"  {key:<{width}}  {n:>12,d}  {n / 1e6:8.3f}M")


def parse(argv: list[str]):
    return parse_lazy("action-dit", COMMANDS, argv)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--version"]:
        print(f"action-dit {__version__}")
        return 0
    return run_command("action-dit", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
