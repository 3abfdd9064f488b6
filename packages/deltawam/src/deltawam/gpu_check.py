"""`./run gpu-check`: every measurement that needs a GPU, as one prepared run of minutes, for the short windows a GPU
machine is lent in. It runs the CUDA tests and the benchmarks of each package, each as its own command under its
own time limit (a step that fails or runs out of time is reported, and the next one runs), and writes
`docs/gpu/<date>-<gpu>.md` (every step's tables and the machine) and `.json` (the same, with every step's output).

Without CUDA it says so in one line and prints its plan (`--dry-run` prints the plan anywhere)."""

import dataclasses
import datetime
import json
import platform
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Step:
    name: str
    argv: tuple[str, ...]
    timeout_s: int


def plan(work: Path) -> list[Step]:
    """What a GPU window measures, most wanted first: the CUDA tests, then the chunk query at paper size in every
    precision and mode (the whole query as one CUDA graph in a step of its own), batched queries over B environments,
    DeltaWorld's Best-of-Many cost, the Action DiT cache, and the tokenizer's parts. The limits add up to 8 minutes
    (a fresh machine's install not included)."""
    py = sys.executable
    paper = ("deltawam", "bench", "--preset", "paper", "--device", "cuda", "--precisions", "fp32", "bf16",
             "bf16-weights")  # fmt: skip
    return [
        Step("CUDA tests", (py, "-m", "pytest", "-m", "gpu", "-p", "no:cacheprovider", "action-dit/tests",
                            "packages/deltawam/tests"), 90),  # fmt: skip
        Step("deltawam bench: paper chunk query", (*paper, "--modes", "eager", "compile",
             "--out", str(work / "deltawam-bench")), 150),  # fmt: skip
        Step("deltawam bench: paper chunk query as one CUDA graph", (*paper, "--modes", "graph",
             "--out", str(work / "deltawam-bench-graph")), 90),  # fmt: skip
        Step("deltawam bench batch: B = 1, 2, 4, 8 environments at paper size", ("deltawam", "bench", "batch",
             "--preset", "paper", "--out", str(work / "deltawam-batch")), 45),  # fmt: skip
        Step("deltaworld bench: Best-of-Many K = 1 vs 256", ("deltaworld", "bench", "--device", "cuda", "--bf16"), 45),
        Step("action-dit bench: the cache", ("action-dit", "bench", "--device", "cuda"), 30),
        Step("deltatok bench: backbone, tokenizer, RGB head", ("deltatok", "bench", "--device", "cuda", "--parts",
             "backbone", "encoder", "decoder", "rgb_head", "--resolutions", "512", "--batch-sizes", "1", "8"), 30),
    ]  # fmt: skip


@dataclass
class GpuCheckConfig:
    out: str = "docs/gpu"  # the report's folder
    work: str = "runs/gpu-check"  # the benchmarks' own output folders
    dry_run: bool = False  # print the plan, run nothing


def machine() -> dict:
    import torch

    info = {"python": platform.python_version(), "torch": torch.__version__, "cuda": torch.version.cuda,
            "host": platform.node(), "date": datetime.date.today().isoformat()}  # fmt: skip
    if torch.cuda.is_available():
        props = torch.cuda.get_device_properties(0)
        info |= {"gpu": props.name, "gpu_memory_gib": round(props.total_memory / 2**30, 1),
                 "gpus": torch.cuda.device_count()}  # fmt: skip
    try:
        smi = ["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"]
        info["driver"] = subprocess.run(smi, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def run_step(step: Step) -> dict:
    """The step's exit code, wall time, and output (its markdown tables picked out for the report)."""
    start = time.perf_counter()
    try:
        done = subprocess.run(step.argv, capture_output=True, text=True, timeout=step.timeout_s)
        rc, output = done.returncode, done.stdout + done.stderr
    except subprocess.TimeoutExpired as err:
        rc, output = "timeout", f"{err.stdout or ''}{err.stderr or ''}"
        output = output.decode(errors="replace") if isinstance(output, bytes) else output
    except OSError as err:
        rc, output = "not run", f"{type(err).__name__}: {err}"
    tables = [line for line in output.splitlines() if re.match(r"^\s*\|", line)]
    return {"step": step.name, "argv": list(step.argv), "rc": rc, "wall_s": round(time.perf_counter() - start, 1),
            "tables": tables, "output_tail": output[-4000:]}  # fmt: skip


def report(machine_info: dict, results: list[dict]) -> str:
    lines = [f"# GPU check, {machine_info['date']}: {machine_info.get('gpu', 'no GPU')}", "",
             "Written by `./run gpu-check` (`deltawam.gpu_check`); every figure below is this run's.", "",
             "| | |", "|---|---|", *(f"| {k} | {v} |" for k, v in machine_info.items()), "",
             "| step | result | wall s |", "|---|---|---|"]  # fmt: skip
    lines += [f"| {r['step']} | {'ok' if r['rc'] == 0 else r['rc']} | {r['wall_s']:.0f} |" for r in results]
    for r in results:
        lines += ["", f"## {r['step']}", "", f"`{' '.join(r['argv'])}`", ""]
        lines += r["tables"] or ["```", r["output_tail"][-1500:].strip(), "```"]
    return "\n".join(lines) + "\n"


def gpu_check(config: GpuCheckConfig) -> int:
    import torch

    steps = plan(Path(config.work))
    if config.dry_run or not torch.cuda.is_available():
        if not config.dry_run:
            print("gpu-check: no CUDA device here; nothing to measure. The plan, on a machine with one:")
        for step in steps:
            print(f"- {step.name} (at most {step.timeout_s} s): {' '.join(step.argv)}")
        return 0
    info = machine()
    results = []
    for step in steps:
        print(f"[gpu-check] {step.name} ...", flush=True)
        results.append(run_step(step))
        print(f"[gpu-check] {step.name}: {results[-1]['rc']} in {results[-1]['wall_s']:.0f} s", flush=True)
    gpu = re.sub(r"[^A-Za-z0-9]+", "-", info.get("gpu", "gpu")).strip("-").lower()
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"{info['date']}-{gpu}"
    page = report(info, results)
    stem.with_suffix(".md").write_text(page)
    record = {"machine": info, "steps": results, "config": dataclasses.asdict(config)}
    stem.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
    print(page)
    print(f"[gpu-check] wrote {stem}.md and .json")
    return 0 if all(r["rc"] == 0 for r in results) else 1
