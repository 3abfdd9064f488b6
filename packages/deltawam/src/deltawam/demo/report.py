"""The demo's report folder: `index.md` (the page), `results.json` (every figure on the page), `success.png`,
`curves.png`, `prediction.png`, `futures-rgb.png` (with the RGB head), `future_steps.png` (with `--ablations`) and
`videos/` (rollouts of each policy)."""

import json
import math
import shutil
from pathlib import Path

from deltawam_common.files import atomic_write
from deltawam_envs.pickplace import OBJECT_STATE
from deltawam_envs.results import outcome_table

from deltawam.demo.config import SHIPPED_BACKBONE
from deltawam.demo.stages import finished
from deltawam.probe import markdown as probe_markdown

GOAL = 0.8  # the goal: the DeltaWAM policy succeeds in at least 80% of episodes
TOKEN_VS_COPY = 0.75  # DeltaTok's held-out error at most this times copy-previous's
OTHER_VS_OWN = 2.0  # and another pair's token at least this times its own: the token carries the change
BUDGET_MIN = 20.0  # the default run, every stage, on 2 cores
LABELS = {"expert": "scripted expert", "deltawam": "DeltaWAM (delta tokens)", "current-dino": "current DINO only",
          "decoded-future-dino": "decoded future DINO"}  # fmt: skip


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def difference_interval(a: tuple[int, int], b: tuple[int, int], z: float = 1.96) -> tuple[float, float]:
    """95% interval of rate a - rate b from two (successes, episodes), Newcombe's hybrid of their Wilson intervals:
    whether an ordering of two success rates is more than the episodes' draw."""
    (pa, (la, ua)), (pb, (lb, ub)) = ((k / n, wilson(k, n, z)) for k, n in (a, b))
    d = pa - pb
    return (d - math.hypot(pa - la, ub - pb), d + math.hypot(ua - pa, pb - lb))


def read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def cycle_metrics(folders: list[Path]) -> list[dict]:
    """The metrics of a policy's training cycles as one run: each cycle's steps after the last of the one before."""
    rows, offset = [], 0
    for folder in folders:
        cycle = read_jsonl(folder / "metrics.jsonl")
        rows += [{**r, "step": r["step"] + offset} if "step" in r else r for r in cycle]
        offset += max((r["step"] for r in cycle if "step" in r), default=0)
    return rows


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_success(policies: dict[str, dict], path: Path) -> None:
    plt = _plt()
    names = list(policies)
    rates = [policies[n]["success_rate"] for n in names]
    cis = [wilson(policies[n]["successes"], policies[n]["episodes"]) for n in names]
    err = [
        [r - lo for r, (lo, _) in zip(rates, cis, strict=True)],
        [hi - r for r, (_, hi) in zip(rates, cis, strict=True)],
    ]
    fig, ax = plt.subplots(figsize=(1.6 + 1.5 * len(names), 3.4))
    colors = ["0.55", "C0", "C1", "C2"][: len(names)]
    ax.bar(range(len(names)), rates, yerr=err, capsize=4, color=colors)
    for i, n in enumerate(names):
        top = cis[i][1] if math.isfinite(cis[i][1]) else rates[i]
        ax.text(i, top + 0.02, f"{policies[n]['successes']}/{policies[n]['episodes']}", ha="center", fontsize=8)
    ax.axhline(GOAL, color="k", ls=":", lw=1, label=f"goal {GOAL:.0%}")
    ax.set_xticks(range(len(names)), [LABELS.get(n, n).replace(" (", "\n(") for n in names], fontsize=8)
    ax.set_ylim(0, 1.25)  # room above the counts for the legend
    ax.set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_ylabel("success rate (95% Wilson interval)")
    ax.set_title("built-in pick-and-place, closed loop", fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_curves(curves: dict[str, list[dict]], path: Path) -> None:
    """One panel per training stage: the loss against the step (and the tokenizer's copy-previous baseline)."""
    plt = _plt()
    stages = [s for s in ("tokenizer", "world", "policy") if any(k.startswith(s) for k in curves)]
    fig, axes = plt.subplots(1, max(1, len(stages)), figsize=(4.2 * max(1, len(stages)), 3.2))
    axes = [axes] if len(stages) <= 1 else list(axes)
    titles = {"tokenizer": "DeltaTok (log-cosh on DINO maps)", "world": "DeltaWorld (Best-of-Many smooth-L1)",
              "policy": "Action DiT (flow matching)"}  # fmt: skip
    for ax, stage in zip(axes, stages, strict=False):
        for name, rows in curves.items():
            if not name.startswith(stage):
                continue
            rows = [r for r in rows if "loss" in r and "step" in r]
            label = name.split(":", 1)[1] if ":" in name else "loss"
            ax.plot([r["step"] for r in rows], [r["loss"] for r in rows], label=label)
            if stage == "tokenizer" and rows and "copy_prev" in rows[0]:
                ax.plot([r["step"] for r in rows], [r["copy_prev"] for r in rows], "k--", label="copy previous")
        ax.set_title(titles[stage], fontsize=9)
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_future_steps(sweep: dict[int, dict], trained: int, path: Path) -> None:
    """Success against the number of predicted future steps per view at test time (the paper's test-time ablation)."""
    plt = _plt()
    steps = sorted(sweep)
    rates = [sweep[s]["success_rate"] for s in steps]
    cis = [wilson(sweep[s]["successes"], sweep[s]["episodes"]) for s in steps]
    fig, ax = plt.subplots(figsize=(4.4, 3.2))
    ax.fill_between(steps, [c[0] for c in cis], [c[1] for c in cis], color="C0", alpha=0.15, label="95% interval")
    ax.plot(steps, rates, "C0-o", label="built-in task")
    ax.axvline(trained, color="k", ls="--", lw=1, label=f"trained ({trained} steps)")
    ax.set_xticks(steps)
    ax.set_xlabel("predicted future steps per view (test time)")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def copy_videos(eval_folder: Path, name: str, dest: Path) -> list[str]:
    out = []
    for i, video in enumerate(sorted((eval_folder / "videos").glob("*.mp4"))):
        target = dest / f"{name}-{i}.mp4"
        shutil.copyfile(video, target)
        out.append(f"videos/{target.name}")
    return out


def prediction_table(summary: dict) -> list[str]:
    horizons = summary["horizon"]
    lines = ["| metric | method | " + " | ".join(f"+{h}" for h in horizons) + " |",
             "|---|---|" + "---|" * len(horizons)]  # fmt: skip
    names = {"copy_last": "copy last", "best_of_k": f"best of {summary['num_samples']}",
             "mean_of_k": f"mean of {summary['num_samples']}", "per_sample": "one sample",
             "decoded_gt_tokens": "true tokens, decoded",
             "decoded_other_clip_tokens": "another clip's tokens, decoded",
             "mean_of_k_other_instruction": f"mean of {summary['num_samples']}, another instruction"}  # fmt: skip
    for metric in ("mse", "cosine", "token_mse"):
        for method, values in summary.get(metric, {}).items():
            lines.append(f"| {metric} | {names.get(method, method)} | " + " | ".join(f"{v:.4f}" for v in values) + " |")
    return lines


def facts(policies: dict[str, dict], pred: dict, tokenizer_eval: dict) -> list[str]:
    """What the run itself says about where the policy's success comes from, or why it does not come."""
    out = []
    if "expert" in policies:
        e = policies["expert"]
        out.append(f"- The task is solvable from these layouts: the scripted expert that recorded the demonstrations "
                   f"(it reads the true state) succeeds in {e['successes']}/{e['episodes']}.")  # fmt: skip
    if "current-dino" in policies:
        ours, base = policies["deltawam"], policies["current-dino"]
        diff = ours["success_rate"] - base["success_rate"]
        out.append(f"- Predicted delta tokens vs none: DeltaWAM {ours['success_rate']:.0%} against current-DINO-only "
                   f"{base['success_rate']:.0%} ({diff:+.0%}).")  # fmt: skip
    if tokenizer_eval:  # the held-out pairs, not a training batch
        own, copy, other = (tokenizer_eval[k]["mse"] for k in ("deltatok", "copy_previous", "other_pair_token"))
        carried = (
            "its token carries the change"
            if other / own >= OTHER_VS_OWN
            else "the decoder guesses most of the change from the previous map, and the token adds little"
        )
        out.append(f"- DeltaTok on held-out pairs: {own / copy:.2f} x copy-previous's error; another pair's token "
                   f"costs {other / own:.2f} x its own: {carried}.")  # fmt: skip
    mse = pred["mse"]
    gain = [1 - b / c for b, c in zip(mse["mean_of_k"], mse["copy_last"], strict=True)]
    line = (f"- DeltaWorld (mean of {pred['num_samples']}) vs copy-last, feature MSE: "
            + ", ".join(f"+{h}: {g:+.1%}" for h, g in zip(pred["horizon"], gain, strict=True))
            + " (positive = better than copy-last)")  # fmt: skip
    if "decoded_gt_tokens" in mse:
        ceiling = 1 - mse["decoded_gt_tokens"][-1] / mse["copy_last"][-1]
        line += f"; the true tokens, decoded, reach {ceiling:+.1%} at +{pred['horizon'][-1]} (the tokenizer's ceiling)"
    if "decoded_other_clip_tokens" in mse:  # the decoder alone, knowing nothing of this clip's future
        other = 1 - mse["decoded_other_clip_tokens"][-1] / mse["copy_last"][-1]
        line += f"; another clip's true tokens, decoded from this clip's last map, reach {other:+.1%}"
    out.append(line + ".")
    # the same noise, another clip's instruction: in the maps, and in the tokens the DiT reads (before the decoder)
    for metric, space, flag in (("mse", "feature", "reads_instruction"),
                                ("token_mse", "token", "reads_instruction_in_tokens")):  # fmt: skip
        errors = pred.get(metric, {})
        if "mean_of_k_other_instruction" in errors:
            cost = [w / m - 1 for w, m in zip(errors["mean_of_k_other_instruction"], errors["mean_of_k"], strict=True)]
            beyond = "beyond" if pred.get(flag) else "not beyond"
            out.append(f"- DeltaWorld given another clip's instruction: the {space} error of its mean of "
                       f"{pred['num_samples']} changes by "
                       + ", ".join(f"+{h}: {c:+.2%}" for h, c in zip(pred["horizon"], cost, strict=True))
                       + f" (0: the forecast ignores the instruction; {beyond} two paired standard errors at every "
                       "horizon).")  # fmt: skip
    return out


PROBE_METRICS = ("block_error_cm", "pad_identity_accuracy", "pad_error_cm", "map_mae")


def verdict(policies: dict[str, dict], seeds: dict, success_goal: dict, object_state: bool) -> str:
    """The page's first line: `goals()`'s verdict on DeltaWAM's success, with the counts behind it (with several
    training seeds, their mean and the pooled counts)."""
    ours = seeds.get("deltawam") or policies["deltawam"]
    rate = success_goal["measured"]
    lo, hi = wilson(ours["successes"], ours["episodes"])
    reached = "reached" if success_goal["reached"] else "**not reached**"
    inputs = "images and the true object state" if object_state else "images alone"
    rates = ours.get("rates", [])
    measured = (f"the mean of {len(rates)} training seeds ({', '.join(f'{r:.0%}' for r in rates)}) = {rate:.0%}, "
                f"pooled {ours['successes']}/{ours['episodes']}" if rates else
                f"{ours['successes']}/{ours['episodes']} = {rate:.0%}")  # fmt: skip
    return (f"Goal ({GOAL:.0%} success for the DeltaWAM policy): {reached}: {measured} (95% interval "
            f"{lo:.0%}-{hi:.0%}), from {inputs}.")  # fmt: skip


def goals(policies: dict, seeds: dict, pred: dict, tokenizer_eval: dict, run: dict, fresh: bool) -> dict[str, dict]:
    """Each of the demo's goals as this run measured it: {name: {"measured", "goal", "reached"}}. With several
    training seeds (`--seeds`) the success goals read their mean: one seed's rate says little of the recipe; the
    ordering also carries the 95% interval of the difference (pooled episodes). The world model's margin is the
    smallest relative one over the horizons, mean and best of K, reached when the forecast beats the control by two
    paired standard errors at every horizon (`deltaworld eval`'s flags); the wall time is a goal only of an
    invocation that ran every stage (`fresh`)."""

    def goal(measured: float, text: str, reached: bool, **more) -> dict:
        return {"measured": measured, "goal": text, "reached": bool(reached), **more}

    def success(variant: str) -> float:
        return seeds[variant]["mean"] if variant in seeds else policies[variant]["success_rate"]

    def counts(variant: str) -> tuple[int, int]:
        pooled = seeds.get(variant, policies[variant])
        return pooled["successes"], pooled["episodes"]

    over = f", the mean of {len(seeds['deltawam']['rates'])} training seeds" if "deltawam" in seeds else ""
    ours = success("deltawam")  # a mean of k / n: 0.8 may come out a rounding error below it
    out = {"deltawam_success": goal(ours, f">= {GOAL:.0%}{over}", ours >= GOAL - 1e-9)}
    if "current-dino" in policies:
        gap = ours - success("current-dino")
        interval = difference_interval(counts("deltawam"), counts("current-dino"))
        out["deltawam_minus_current_dino"] = goal(gap, f">= 0 (the paper's ordering){over}", gap >= -1e-9)
        out["deltawam_minus_current_dino"]["interval95"] = interval
    if tokenizer_eval:
        own, copy, other = (tokenizer_eval[k]["mse"] for k in ("deltatok", "copy_previous", "other_pair_token"))
        out["deltatok_vs_copy_previous"] = goal(own / copy, f"<= {TOKEN_VS_COPY:g}", own / copy <= TOKEN_VS_COPY)
        out["other_pair_token_vs_own"] = goal(other / own, f">= {OTHER_VS_OWN:g}", other / own >= OTHER_VS_OWN)
    mse = pred["mse"]
    for control, flags in (("copy_last", "beats_copy_last"), ("decoded_other_clip_tokens", "beats_other_clip_tokens")):
        if control in mse:
            margin = min(
                1 - f / c for k in ("mean_of_k", "best_of_k") for f, c in zip(mse[k], mse[control], strict=True)
            )
            out[f"world_vs_{control}"] = goal(margin, "> 0 at every horizon, by 2 paired standard errors",
                                              all(pred[flags].values()))  # fmt: skip
    minutes = run["wall_s"] / 60
    out["wall_minutes"] = goal(minutes, f"<= {BUDGET_MIN:g}, one invocation that ran every stage",
                               fresh and minutes <= BUDGET_MIN, whole_run=fresh)  # fmt: skip
    return out


# Each goal's row on the page: its name and how its measured value reads.
GOAL_ROWS = {"deltawam_success": ("DeltaWAM success rate", "{:.1%}"),
             "deltawam_minus_current_dino": ("DeltaWAM - current DINO only", "{:+.1%}"),
             "deltatok_vs_copy_previous": ("DeltaTok error / copy-previous's (held-out pairs)", "{:.2f} x"),
             "other_pair_token_vs_own": ("another pair's token / its own token (held-out pairs)", "{:.2f} x"),
             "world_vs_copy_last": ("DeltaWorld's smallest margin over copy-last", "{:.2%}"),
             "world_vs_decoded_other_clip_tokens": ("DeltaWorld's smallest margin over another clip's tokens",
                                                    "{:.2%}"),
             "wall_minutes": ("wall time", "{:.0f} min")}  # fmt: skip


def goal_lines(table: dict[str, dict]) -> list[str]:
    lines = ["## Goals", "", "| goal | measured | target | verdict |", "|---|---|---|---|"]
    for name, g in table.items():
        verdict = "reached" if g["reached"] else "**not reached**"
        if name == "wall_minutes" and not g["whole_run"]:  # a resumed invocation's wall is not the run's
            verdict = "not measured: this invocation skipped or resumed stages"
        label, value = GOAL_ROWS[name]
        measured = value.format(g["measured"])
        if "interval95" in g:
            measured += " (95%: {:+.1%} to {:+.1%})".format(*g["interval95"])
        lines.append(f"| {label} | {measured} | {g['goal']} | {verdict} |")
    return [*lines, ""]


def write_report(cfg, paths, results: dict, sweep: dict, prediction: dict, run: dict, probes: dict,
                 tokenizer_eval: dict, robustness: dict) -> Path:  # fmt: skip
    """Gathers every stage's output into `paths.report`; returns the folder."""
    report = paths.report
    (report / "videos").mkdir(parents=True, exist_ok=True)
    runs = {k: v["result"] for k, v in results.items() if isinstance(v, dict) and "result" in v
            and not k.startswith("deltawam-f")}  # fmt: skip
    policies = {k: v for k, v in runs.items() if "-seed" not in k}  # the first training seed of each
    seeds = seed_table(runs, cfg.seeds)
    sweep_results = {int(s): r["result"] for s, r in sweep.items()}
    records = [(p, json.loads(p.read_text())) for p in paths.out.rglob("stage.json") if report not in p.parents]
    records.sort(key=lambda pr: pr[1].get("finished_unix", 0.0))  # in the order they ran
    stages = {str(p.parent.relative_to(paths.out)): round(r["wall_s"], 1) for p, r in records}
    commits = {str(p.parent.relative_to(paths.out)): r.get("commit") for p, r in records}  # None: not recorded
    fresh = all(r.get("finished_unix", 0.0) >= run["started_unix"] and not r.get("resumed") for _, r in records)

    curves = {"tokenizer": read_jsonl(paths.tokenizer / "metrics.jsonl"),
              "world": read_jsonl(paths.world / "metrics.jsonl")}  # fmt: skip
    for variant in policies:
        if variant != "expert":
            curves[f"policy:{LABELS.get(variant, variant)}"] = cycle_metrics(
                [paths.policy(variant, cycle=c) for c in range(1, cfg.policy_cycles + 1)])  # fmt: skip
    plot_success(policies, report / "success.png")
    plot_curves(curves, report / "curves.png")
    pred = prediction["result"]
    shutil.copyfile(paths.prediction / "metrics.png", report / "prediction.png")
    head = finished(paths.rgb_head)
    rgb_head = head["result"] if head else None
    if "rgb" in pred:
        shutil.copyfile(pred["rgb"]["picture"], report / "futures-rgb.png")
    if sweep_results:
        plot_future_steps(sweep_results, results["sweep_trained_steps"], report / "future_steps.png")
    videos = {name: copy_videos(paths.evaluation(name), name, report / "videos") for name in policies}

    table = goals(policies, seeds, pred, tokenizer_eval, run, fresh)
    summary = {
        "goal": GOAL,
        "goal_reached": table["deltawam_success"]["reached"],
        "goals": table,
        "success": {k: {**v, "wilson95": wilson(v["successes"], v["episodes"])} for k, v in policies.items()},
        "seeds": seeds,
        "robustness": {"severity": cfg.severity, **robustness},
        "future_steps_sweep": {str(k): v for k, v in sweep_results.items()},
        "prediction": pred,
        "backbone_probe": {k: {m: v[m] for m in PROBE_METRICS} for k, v in probes.items()},
        "tokenizer_heldout": tokenizer_eval,
        "rgb_head_heldout": rgb_head,
        "stage_wall_s": stages,
        "stage_commits": commits,
        "this_run": run,
        "videos": videos,
        "config": json.loads(json.dumps(cfg, default=lambda o: o.__dict__)),
    }
    atomic_write(report / "results.json", lambda p: Path(p).write_text(json.dumps(summary, indent=2) + "\n"))
    if "policies' backbone" in probes:
        shutil.copyfile(paths.probe("backbone") / "probe.png", report / "probe.png")
    page = render_page(cfg, policies, sweep_results, results.get("sweep_trained_steps"), pred, stages, commits, run,
                       videos, probes, tokenizer_eval, seeds, robustness, rgb_head, table)  # fmt: skip
    atomic_write(report / "index.md", lambda p: Path(p).write_text(page))
    return report


def backbone_lines(cfg, probes: dict) -> list[str]:
    b = cfg.model.backbone
    if b.random_init:
        return [f"- Backbone: a **randomly initialised** DINOv3-architecture ViT ({b.num_layers} blocks, width "
                f"{b.hidden_size}, patch {b.patch_size}), frozen."]  # fmt: skip
    shipped = Path(b.model).resolve() == SHIPPED_BACKBONE.resolve()
    what = "a pretrained DINOv3"  # any other folder or hub id is named as given
    if cfg.pretrain_backbone or shipped:  # ours: say how it was made
        made = "pretrained inside this run (`--pretrain-backbone`)" if cfg.pretrain_backbone else "shipped"
        what = (
            f"the built-in task's pretrained DINOv3-architecture ViT, {made} (`deltawam pretrain-backbone`: "
            "masked image modelling with the dense segmentation objective; see the shipped PROVENANCE.md)"
        )
    lines = [f"- Backbone: {what}, loaded from `{b.model}` as released DINOv3 weights are, frozen."]
    if probes:
        lines += ["", "Its dense linear probe on held-out renders (`deltawam probe`; lower error, higher accuracy is "
                  "better):", "", *probe_markdown(list(probes.items())).splitlines(), "",
                  "![probe](probe.png)" if "policies' backbone" in probes else "", ""]  # fmt: skip
    return lines


def seed_table(runs: dict[str, dict], n: int) -> dict:
    """Per policy with `n` > 1 training seeds: each seed's success, their mean and spread, the pooled interval."""
    if n <= 1:
        return {}
    table = {}
    for variant in (v for v in runs if "-seed" not in v and v != "expert"):
        rows = [runs[variant]] + [runs[f"{variant}-seed{r}"] for r in range(1, n) if f"{variant}-seed{r}" in runs]
        rates = [r["success_rate"] for r in rows]
        hits, total = sum(r["successes"] for r in rows), sum(r["episodes"] for r in rows)
        mean = sum(rates) / len(rates)
        std = math.sqrt(sum((x - mean) ** 2 for x in rates) / max(1, len(rates) - 1))
        table[variant] = {"rates": rates, "mean": mean, "std": std, "successes": hits, "episodes": total,
                          "pooled_wilson95": wilson(hits, total)}  # fmt: skip
    return table


def seed_lines(seeds: dict) -> list[str]:
    if not seeds:
        return []
    n = max(len(v["rates"]) for v in seeds.values())
    lines = ["## Training seeds", "", "Each policy trained from " + str(n) + " seeds (the same data, DeltaTok and "
             "DeltaWorld), each evaluated on the same episodes:", "",
             "| policy | " + " | ".join(f"seed {i}" for i in range(n)) + " | mean +- sd | pooled | 95% interval |",
             "|---" * (n + 4) + "|"]  # fmt: skip
    for name, v in seeds.items():
        lo, hi = v["pooled_wilson95"]
        cells = " | ".join(f"{r:.0%}" for r in v["rates"])
        lines.append(f"| {LABELS.get(name, name)} | {cells} | {v['mean']:.0%} +- {v['std']:.0%} | "
                     f"{v['successes']}/{v['episodes']} | {lo:.0%}-{hi:.0%} |")  # fmt: skip
    return [*lines, ""]


def tokenizer_lines(cfg, metrics: dict) -> list[str]:
    ours, copy, other = (metrics[k]["mse"] for k in ("deltatok", "copy_previous", "other_pair_token"))
    lines = ["## DeltaTok on held-out pairs", "",
             f"Pairs of frames of the held-out episodes (seeds from {cfg.heldout_seed}), 1/25-1/3 s apart (training "
             f"pairs reach {cfg.tokenizer_max_gap_s:g} s), the current frame's DINO map reconstructed through the "
             "one-token bottleneck (`deltatok eval`):", "",
             "| reconstruction | MSE | cosine |", "|---|---|---|"]  # fmt: skip
    names = {"deltatok": "DeltaTok (its own token)", "copy_previous": "copy previous",
             "other_pair_token": "another pair's token, decoded"}  # fmt: skip
    lines += [f"| {names[k]} | {v['mse']:.4f} | {v['cosine']:.4f} |" for k, v in metrics.items() if k in names]
    lines += ["", f"DeltaTok's error is {ours / copy:.2f} x copy-previous's (goal at most 0.75) and another pair's "
              f"token costs {other / ours:.2f} x its own (goal at least 2).", ""]  # fmt: skip
    return lines


def outcome_lines(policies: dict) -> list[str]:
    """How each policy's episodes ended: its ways of failing say which skill it lacks (a stage finished before
    outcomes were recorded has none)."""
    table = outcome_table({LABELS.get(k, k): r.get("outcomes", {}) for k, r in policies.items()}, "policy")
    return ["## How the episodes ended", "", *table, ""] if table else []


def robustness_lines(cfg, policies: dict, robustness: dict) -> list[str]:
    if not robustness:
        return []
    lines = ["## Robustness", "", f"Success under each perturbation family of `deltawam_envs` at severity "
             f"{cfg.severity:g} ({cfg.robustness_trials} episodes each, from seed {cfg.eval_seed}; clean: the main "
             "evaluation):", "", "| policy | clean | " + " | ".join(cfg.robustness) + " |",
             "|---" * (len(cfg.robustness) + 2) + "|"]  # fmt: skip
    for v in ("deltawam", "current-dino"):
        cells = [f"{robustness[f'{v}-{f}']['successes']}/{robustness[f'{v}-{f}']['episodes']}" for f in cfg.robustness]
        clean = policies[v]
        lines.append(f"| {LABELS.get(v, v)} | {clean['successes']}/{clean['episodes']} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def rgb_lines(cfg, pred: dict, head: dict | None) -> list[str]:  # head: the rgb-head stage's result
    """The forecasts as pictures: PSNR per horizon through the demo's RGB head, and held-out clips drawn."""
    if "rgb" not in pred or head is None:
        return []
    rgb, k = pred["rgb"], pred["num_samples"]
    names = {"copy_last": "copy last", "best_of_k": f"best of {k}", "mean_of_k": f"mean of {k} (one map)",
             "per_sample": "one sample", "truth_via_head": "the true future through the head (ceiling)"}  # fmt: skip
    lines = ["### As pictures", "",
             f"Every map drawn by a DINO-to-RGB head (`deltatok train-rgb`, {cfg.rgb_head_steps} steps on the recorded "
             f"frames; {head['psnr_db']:.1f} dB on {head['frames']} frames of the held-out "
             "episodes) and scored by PSNR against the true frame (dB, higher is better). The head's own error bounds "
             "every drawn forecast: compare a forecast with the ceiling row as much as with copy-last.", "",
             "| method | " + " | ".join(f"+{h}" for h in pred["horizon"]) + " |",
             "|---|" + "---|" * len(pred["horizon"])]  # fmt: skip
    lines += [f"| {label} | " + " | ".join(f"{v:.2f}" for v in rgb[m]) + " |" for m, label in names.items()]
    return lines + [
        "",
        "Per clip: the true frames, the true future through the head, and the best-of-K forecast "
        "after the true context (the first view).",
        "",
        "![forecasts as pictures](futures-rgb.png)",
        "",
    ]


def render_page(cfg, policies, sweep, trained, pred, stages, commits, run, videos, probes, tokenizer_eval, seeds,
                robustness, rgb_head, goal_table: dict) -> str:  # fmt: skip
    m = cfg.model
    lines = ["# DeltaWAM demo: the built-in pick-and-place task", "",
             verdict(policies, seeds, goal_table["deltawam_success"], cfg.object_state), "",
             *(["Where not said otherwise, the figures below are each policy's first training seed's (seed 0); the "
                "training seeds' table has every seed's.", ""] if seeds else []),
             "| policy | success | episodes | 95% interval | mean steps |", "|---|---|---|---|---|"]  # fmt: skip
    for name, r in policies.items():
        lo, hi = wilson(r["successes"], r["episodes"])
        steps = f"{r['mean_steps']:.0f}" if r.get("mean_steps") is not None else "-"
        lines.append(f"| {LABELS.get(name, name)} | {r['success_rate']:.0%} | {r['episodes']} | {lo:.0%}-{hi:.0%} "
                     f"| {steps} |")  # fmt: skip
    lines += ["", "![success rates](success.png)", "", *goal_lines(goal_table), *outcome_lines(policies),
              *seed_lines(seeds), *robustness_lines(cfg, policies, robustness)]  # fmt: skip
    lines += ["## Reading the numbers", "", *facts(policies, pred, tokenizer_eval), ""]
    lines += [
        "## What ran",
        "",
        f"- {cfg.episodes} expert demonstrations (seeds from {cfg.seed} on, failed ones left out) recorded as a "
        f"LeRobot v3 dataset at {m.resolution} px, views {', '.join(m.cameras)}; evaluation episodes are seeded from "
        f"{cfg.eval_seed} (other layouts than the training ones). "
        + (
            f"Recorded with DART noise {cfg.noise} on the executed arm actions (the dataset holds the expert's own). "
            if cfg.noise
            else ""
        )
        + ("The expert turns the gripper to the block." if cfg.turn else "The expert keeps the gripper's yaw."),
        *backbone_lines(cfg, probes),
        *(
            [
                "- **Object state (an ablation)**: the policies' state also holds the true block pose and target pad "
                f"({', '.join(OBJECT_STATE)}) after the robot's 9 values; the images still feed DeltaWorld and the "
                "DiT."
            ]
            if cfg.object_state
            else ["- Vision only: the policies see the two views, the robot's 9 values and the instruction."]
        ),
        f"- DeltaTok tiny ({cfg.tokenizer_steps} steps), DeltaWorld tiny from scratch ({cfg.world_steps} steps, "
        f"Best-of-{cfg.world_candidates}), Action DiT {m.dit_depth} x {m.dit_width} ({cfg.policy_cycles} x "
        f"{cfg.policy_steps} steps, a warm restart between cycles, batch {cfg.policy_batch}, {cfg.policy_rollouts} "
        f"DeltaWorld branches per sample, the best one with probability {cfg.policy_p_oracle:g}, else a random "
        f"one). The current-DINO-only policy has the same training and inference; it sees no predicted future. "
        f"Executed-action history: "
        f"{m.history or 'none'}.",
        f"- Closed loop: {cfg.trials} episodes per policy, at most {cfg.max_steps or 150} steps, {m.execute} actions "
        f"executed per chunk of {m.horizon}, {m.flow_steps} Euler steps.",
        "",
        *tokenizer_lines(cfg, tokenizer_eval),
        "## Training curves",
        "",
        "![loss curves](curves.png)",
        "",
        "## Prediction quality against copy-last",
        "",
        f"DeltaWorld's forecasts on {pred['num_clips']} clips of held-out expert episodes (seeds from "
        f"{cfg.heldout_seed}), decoded to DINO maps by DeltaTok, against copying the last context frame, per horizon "
        f"(steps of {m.stride / m.fps:.1f} s).",
        "",
        *prediction_table(pred),
        "",
        "![prediction vs copy-last](prediction.png)",
        "",
        *rgb_lines(cfg, pred, rgb_head),
    ]
    if sweep:
        lines += ["## Future steps at test time", "",
                  f"The DeltaWAM policy (trained with {trained} future steps per view) evaluated with fewer predicted "
                  "steps, as in the paper's test-time ablation (figure 'Training and Test Ablations' (b)).", "",
                  "| future steps | success | episodes |", "|---|---|---|"]  # fmt: skip
        for s in sorted(sweep):
            lines.append(f"| {s} | {sweep[s]['success_rate']:.0%} | {sweep[s]['episodes']} |")
        lines += ["", "![success vs future steps](future_steps.png)", ""]
    lines += ["## Rollout videos", ""]
    for name, files in videos.items():
        links = ", ".join(f"[{Path(f).name}]({f})" for f in files) or "none"
        lines.append(f"- {LABELS.get(name, name)}: {links}")
    ms, me = run["machine_start"], run["machine_end"]
    lines += ["", "## Time and machine", "",
              f"This invocation: {run['wall_s'] / 60:.1f} min wall, {run['cpu_s'] / 60:.1f} min of CPU time "
              "(user + system, child processes included; finished stages are skipped on a rerun). Machine: "
              f"{ms['cpu']}, {ms['cores']} cores, torch threads {ms['torch_threads']}; load average "
              f"{ms['load_average'][0]:.1f} at the start, {me['load_average'][0]:.1f} at the end.", "",
              "| stage folder | wall s (when it ran) | commit |", "|---|---|---|"]  # fmt: skip
    lines += [f"| {k} | {v:.0f} | {commits[k] or 'not recorded'} |" for k, v in stages.items()]
    lines.append(f"| total | {sum(stages.values()):.0f} | |")
    return "\n".join(lines) + "\n"
