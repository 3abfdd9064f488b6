"""The tables of `deltawam bench` (markdown, for the README) and the verdict on the goals."""

import json
from pathlib import Path

from deltawam_common.files import atomic_write

from deltawam.bench.query import STAGES

CPU_FLOOR_FACTOR = 2.0  # CPU goal: bf16 within 2x of the floor of the counted FLOPs at the measured matmul rate
H100_MS, H100_GB = 20.0, 2.0  # CUDA goal on one H100: per chunk, peak allocated memory (GB = 1e9 bytes)


def write_report(out: str | Path, name: str, result: dict, table: str) -> None:
    """`<out>/<name>.json` (every record) and `<out>/<name>.md` (the table), each written whole, and the table
    printed: the one way every `deltawam bench` command reports."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(result, indent=2, default=str) + "\n"
    atomic_write(out / f"{name}.json", lambda tmp: Path(tmp).write_text(text))
    atomic_write(out / f"{name}.md", lambda tmp: Path(tmp).write_text(table + "\n"))
    print(table)


def ok(records: list[dict]) -> list[dict]:
    return [r for r in records if "error" not in r]


def peak_bytes(r: dict) -> float | None:
    m = r["memory"]
    if "peak_mb" in m:
        return m["peak_mb"] * 2**20
    if m.get("peak_above_start_mb") is None:
        return None
    return (m["peak_above_start_mb"] + r["resident_weights_mb"]) * 2**20


def floors_at_the_best_rate(records: list[dict]) -> None:
    """Every case's floor at the best matrix-product rate of its dtype measured anywhere in the run (in place): a
    case whose own process measured a slow rate (a loaded core, a compile worker beside it) must not get a low floor
    and so a flattering `of_floor`. The case's own rate stays in `matmul`; `floor_rate` says which case measured
    the rate used."""
    best: dict[str, tuple[float, str]] = {}
    for r in ok(records):
        dtype, rate = r["matmul"]["dtype"], r["matmul"]["tflop_s"]
        if rate > best.get(dtype, (0.0, ""))[0]:
            best[dtype] = (rate, f"{r['precision']} {r['mode']}")
    for r in ok(records):
        rate, case = best[r["matmul"]["dtype"]]
        r["floor_rate"] = {"tflop_s": rate, "dtype": r["matmul"]["dtype"], "measured_in": case}
        r["floor_ms"] = 1e3 * r["flops"]["counted_chunk"] / (rate * 1e12)
        r["of_floor"] = r["latency_ms"]["chunk"]["median_ms"] / r["floor_ms"]


def summary(records: list[dict]) -> dict:
    """The goal of the device (they are stated in bf16), against the bf16 cases (autocast or bf16-resident)."""
    good = [r for r in ok(records) if r["precision"].startswith("bf16")]
    if not good:
        return {"verdict": "no bf16 case ran: the goals are stated in bf16"}
    chunk = lambda r: r["latency_ms"]["chunk"]["median_ms"]  # noqa: E731
    if good[0]["device"].startswith("cuda"):
        fits = lambda r: peak_bytes(r) is not None and peak_bytes(r) <= H100_GB * 1e9  # noqa: E731
        passing = [r for r in good if chunk(r) <= H100_MS and fits(r)]
        best = min(passing or good, key=chunk)
        peak = peak_bytes(best)
        return {"goal": f"one H100, bf16: <= {H100_MS:g} ms per chunk and <= {H100_GB:g} GB peak allocated "
                        f"(meaningful on an H100 only)",
                "best": f"{best['precision']} {best['mode']}", "chunk_median_ms": chunk(best),
                "peak_gb": None if peak is None else peak / 1e9, "floor_ms": best["floor_ms"],
                "reached": bool(passing)}  # fmt: skip
    best = min(good, key=lambda r: r["of_floor"])
    rate = best.get("floor_rate", {})
    return {"goal": f"CPU, bf16: within {CPU_FLOOR_FACTOR:g}x of the FLOP floor (counted FLOPs at the best bf16 "
                    f"matmul rate of the run: {rate.get('tflop_s', 0):.3f} TFLOP/s, in case "
                    f"{rate.get('measured_in', '?')})",
            "best": f"{best['precision']} {best['mode']}", "chunk_median_ms": chunk(best),
            "floor_ms": best["floor_ms"], "of_floor": best["of_floor"],
            "reached": bool(best["of_floor"] <= CPU_FLOOR_FACTOR)}  # fmt: skip


def ms(t: dict) -> str:
    return f"{t['median_ms']:.1f} ({t['p90_ms']:.1f})"


def markdown(result: dict) -> str:
    m, records = result["machine"], result["cases"]
    good = ok(records)
    lines = [f"deltawam bench, {result['date']}: {m['device_name']}; torch {m['torch']}"]
    loads = [r["load_average"] for r in good]
    if loads:
        seen = [x for load in loads for x in (load["before"] or [])[:1] + (load["after"] or [])[:1]]
        if seen:
            lines[0] += f"; 1-min load average {min(seen):.1f}-{max(seen):.1f} during the cases"
    if good:
        r = good[0]
        parts = ", ".join(f"{k} {v / 1e6:.1f}M" for k, v in r["params"].items() if k != "total")
        lines.append(f"batch 1, {r['memory_tokens']} memory tokens, {r['warmup']} warm-up + {r['repeats']} timed "
                     f"calls per stage; parameters {r['params']['total'] / 1e6:.1f}M ({parts})")  # fmt: skip
    lines += [
        "",
        "| precision | mode | chunk median (p90) ms | first call ms | FLOP floor ms | of floor | peak memory MB | "
        "matmul TFLOP/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        if "error" in r:
            lines.append(f"| {r['precision']} | {r['mode']} | failed: {r['error'][:80]} | | | | | |")
            continue
        c = r["latency_ms"]["chunk"]
        peak = peak_bytes(r)
        lines.append(
            f"| {r['precision']} | {r['mode']} | {ms(c)} | {c['first_ms']:.0f} | {r['floor_ms']:.1f} | "
            f"{r['of_floor']:.2f}x | {'-' if peak is None else f'{peak / 2**20:.0f}'} | {r['matmul']['tflop_s']:.3f} |"
        )
    if good:
        heads = [f"{r['precision']} {r['mode']} ms" for r in good]
        lines += [
            "",
            "| stage | GFLOP counted | GFLOP by hand | " + " | ".join(heads) + " |",
            "|---|---|---|" + "---|" * len(heads),
        ]
        f = good[0]["flops"]
        for name, label in STAGES:
            cells = [ms(r["latency_ms"][name]) if name in r["latency_ms"] else "in the graph" for r in good]
            lines.append(
                f"| {label} | {f['counted'][name] / 1e9:.2f} | {f['analytic'][name] / 1e9:.2f} | "
                + " | ".join(cells)
                + " |"
            )
        cells = [ms(r["latency_ms"]["chunk"]) for r in good]
        lines.append(
            f"| **chunk query** | {f['counted_chunk'] / 1e9:.2f} | {f['analytic_chunk'] / 1e9:.2f} | "
            + " | ".join(cells)
            + " |"
        )
    s = result["summary"]
    if "reached" in s:
        extra = f", {s['of_floor']:.2f}x the floor" if "of_floor" in s else ""
        if s.get("peak_gb") is not None:
            extra += f", peak {s['peak_gb']:.2f} GB"
        lines += ["", f"goal ({s['goal']}): {'reached' if s['reached'] else 'NOT reached'} "
                      f"(best: {s['best']}, {s['chunk_median_ms']:.1f} ms per chunk, floor "
                      f"{s['floor_ms']:.1f} ms{extra})"]  # fmt: skip
    else:
        lines += ["", s["verdict"]]
    return "\n".join(lines)
