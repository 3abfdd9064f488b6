"""Episode records as JSONL (appended as episodes finish, read back to resume) and the summary table."""

import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np


def read_records(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:  # the last line of a killed run may be cut off
            continue
    return out


def latest_by_key(records: list[dict]) -> dict[str, dict]:
    latest = {}
    for r in records:
        latest[r["key"]] = r
    return latest


def append_record(path: Path, record: dict) -> None:
    with path.open("a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()


def outcome_of(record: dict) -> str:
    """How an episode ended: the env's `outcome`, "error" for one that raised, "unknown" in older logs."""
    return record.get("outcome", "error" if record["status"] == "error" else "unknown")


def count_outcomes(records: list[dict]) -> dict[str, int]:
    """How many episodes ended each way (`outcome_of`), the most common first."""
    return dict(Counter(map(outcome_of, records)).most_common())


def outcome_table(rows: dict[str, dict[str, int]], header: str) -> list[str]:
    """Markdown lines: how each row's episodes ended (success first, then the most common ways of failing); none
    where no episode tells more than success or failure (LIBERO)."""
    totals = Counter()
    for counts in rows.values():
        totals.update(counts)
    if not set(totals) - {"success", "failure", "error", "unknown"}:
        return []
    kinds = sorted(totals, key=lambda k: (k != "success", -totals[k]))
    lines = [f"| {header} | " + " | ".join(kinds) + " |", "|---" * (len(kinds) + 1) + "|"]
    return lines + [f"| {name} | " + " | ".join(str(counts.get(k, 0)) for k in kinds) + " |"
                    for name, counts in rows.items()]  # fmt: skip


def summarize(records: list[dict]) -> dict:
    """Per task: success rate per seed, their mean and standard deviation over seeds, and how the episodes ended (the
    env's `outcome`; "error" for an episode that raised); per suite: the mean over tasks."""
    by_task = defaultdict(lambda: defaultdict(list))
    errors, instructions, ended = defaultdict(int), {}, defaultdict(list)
    for r in latest_by_key(records).values():
        task = f"{r['suite']}:{r['task']}"
        if r["status"] == "error":
            errors[task] += 1
        ended[task].append(r)
        by_task[task][r["seed"]].append(bool(r["success"]))
        instructions.setdefault(task, r.get("instruction", ""))
    tasks = {}
    for task, seeds in sorted(by_task.items()):
        rates = [float(np.mean(v)) for _, v in sorted(seeds.items())]
        tasks[task] = {
            "success_rate": float(np.mean(rates)),
            "std_over_seeds": float(np.std(rates)),
            "per_seed": {str(s): float(np.mean(v)) for s, v in sorted(seeds.items())},
            "episodes": sum(len(v) for v in seeds.values()),
            "errors": errors[task],
            "outcomes": count_outcomes(ended[task]),
            "instruction": instructions[task],
        }
    suites = defaultdict(list)
    for task, row in tasks.items():
        suites[task.split(":")[0]].append(row)
    suite_rows = {}
    for suite, rows in suites.items():
        per_seed = defaultdict(list)
        for row in rows:
            for s, v in row["per_seed"].items():
                per_seed[s].append(v)
        rates = [float(np.mean(v)) for v in per_seed.values()]
        suite_rows[suite] = {
            "success_rate": float(np.mean([r["success_rate"] for r in rows])),
            "std_over_seeds": float(np.std(rates)),
            "tasks": len(rows),
            "episodes": sum(r["episodes"] for r in rows),
            "errors": sum(r["errors"] for r in rows),
        }
    return {"tasks": tasks, "suites": suite_rows}


def format_table(summary: dict) -> str:
    lines = ["| task | success | ± seeds | episodes | errors |", "|---|---|---|---|---|"]
    for task, r in summary["tasks"].items():
        lines.append(
            f"| {task} | {100 * r['success_rate']:.1f}% | {100 * r['std_over_seeds']:.1f} "
            f"| {r['episodes']} | {r['errors']} |"
        )
    for suite, r in summary["suites"].items():
        lines.append(
            f"| **{suite}** ({r['tasks']} tasks) | **{100 * r['success_rate']:.1f}%** | "
            f"{100 * r['std_over_seeds']:.1f} | {r['episodes']} | {r['errors']} |"
        )
    ended = outcome_table({task: r.get("outcomes", {}) for task, r in summary["tasks"].items()}, "task")
    return "\n".join([*lines, *([""] if ended else []), *ended])
