"""Forecast quality per horizon against copy-last (reference doc §2.4): DINO-feature cosine and MSE of the best-of-K
sample (lowest MSE at the last step, as the official evaluation picks it), of the mean of the K samples, and of
repeating the last context frame. Optionally also of the ground-truth future tokens decoded the same way (the ceiling
that the tokenizer sets for any token-space predictor), and of another clip's true tokens decoded from this clip's
last frame: what the decoder alone gives from the last map, without knowing this clip's future (its regression to the
mean). A forecast that beats the latter carries information about this clip's future. For a language-conditioned
model, also the mean of K forecast under another clip's instruction (the same noise): a model that reads the
instruction forecasts worse with the wrong one; one that ignores it, exactly as well. The same two also in token space
(`update_tokens`, against the true future tokens): a decoder that barely uses its token (DeltaTok's other-pair
control near 1) hides in the maps what the forecast tokens, which the policy reads, carry."""

import json
from pathlib import Path

import torch

METHODS = ("copy_last", "best_of_k", "mean_of_k", "per_sample", "decoded_gt_tokens", "decoded_other_clip_tokens",
           "mean_of_k_other_instruction")  # fmt: skip


def cosine(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean over patches of the cosine between feature vectors: (..., N, D) -> (...)."""
    return torch.nn.functional.cosine_similarity(a.float(), b.float(), dim=-1).mean(-1)


def mse(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a.float() - b.float()).pow(2).mean(dim=(-2, -1))


class PerClipScores:
    """Each clip's score per horizon (averaged over views), per metric and method, and the flags a forecast earns
    against its controls: for each `COMPARISONS` entry the paired difference over the clips both methods were scored
    on, with its standard error (`differences`); the flag holds when that difference exceeds `Z` standard errors at
    every horizon: over a few hundred clips a bare `<` flips with the draw (run v7's `reads_instruction` held by
    0.0002%). Clips cut from the same episode are not independent, so the error bar is a lower bound."""

    Z = 2.0
    # {summary key: {flag: (metric, minuend, subtrahend)}}: the flag holds when minuend - subtrahend is beyond Z SE
    COMPARISONS: dict[str, dict[str, tuple[str, str, str]]] = {}

    def __init__(self):
        self.rows: dict[tuple[str, str], list[tuple[int, torch.Tensor]]] = {}  # (metric, method): [(clip, (B, L))]
        self.count = 0

    def _add(self, values: dict[str, dict[str, torch.Tensor]], first: int) -> None:
        """Per metric and method, scores (B, L, V) of the clips `first`.. averaged over views."""
        for metric, per_method in values.items():
            for method, v_blv in per_method.items():
                self.rows.setdefault((metric, method), []).append((first, v_blv.float().mean(-1).cpu()))

    def scores(self, metric: str, method: str) -> torch.Tensor:
        """(clips, L): each clip's score per horizon, NaN where the method was not scored (a control may skip a
        batch, e.g. one holding a single instruction)."""
        rows = self.rows[metric, method]
        out = torch.full((self.count, rows[0][1].shape[-1]), float("nan"))
        for first, v_bl in rows:
            out[first : first + len(v_bl)] = v_bl
        return out

    def difference(self, metric: str, minuend: str, subtrahend: str) -> dict:
        """One method's score minus another's over the clips both were scored on: per horizon, its mean and
        standard error (None from one clip, which can earn no flag; JSON has no infinity)."""
        d = self.scores(metric, minuend) - self.scores(metric, subtrahend)
        d = d[~d.isnan().any(-1)]
        se = (d.std(0) / len(d) ** 0.5).tolist() if len(d) > 1 else None
        return {"mean": d.mean(0).tolist(), "se": se, "clips": len(d)}

    def means(self, metric: str, methods: tuple[str, ...]) -> dict[str, list[float]]:
        return {m: self.scores(metric, m).nanmean(0).tolist() for m in methods if (metric, m) in self.rows}

    def flags(self) -> dict:
        """`differences` and each `COMPARISONS` flag whose methods were scored."""
        out: dict = {"differences": {}}
        for key, flags in self.COMPARISONS.items():
            for flag, (metric, minuend, subtrahend) in flags.items():
                if (metric, minuend) not in self.rows or (metric, subtrahend) not in self.rows:
                    continue
                d = out["differences"][f"{metric}: {minuend} - {subtrahend}"] = self.difference(metric, minuend,
                                                                                                subtrahend)  # fmt: skip
                beats = d["se"] is not None and all(m > self.Z * s for m, s in zip(d["mean"], d["se"], strict=True))
                if flag:
                    out.setdefault(key, {})[flag] = beats
                else:
                    out[key] = beats
        return out


class ForecastMetrics(PerClipScores):
    """Feature-space forecast quality per horizon (the module's docstring); `summary()` gives the per-horizon means
    and the flags (`PerClipScores`): the forecast must err less than each control."""

    COMPARISONS = {
        "beats_copy_last": {"mse_best_of_k": ("mse", "copy_last", "best_of_k"),
                            "mse_mean_of_k": ("mse", "copy_last", "mean_of_k")},
        "beats_other_clip_tokens": {"mse_best_of_k": ("mse", "decoded_other_clip_tokens", "best_of_k"),
                                    "mse_mean_of_k": ("mse", "decoded_other_clip_tokens", "mean_of_k")},
        "reads_instruction": {"": ("mse", "mean_of_k_other_instruction", "mean_of_k")},
        "reads_instruction_in_tokens": {"": ("token_mse", "mean_of_k_other_instruction", "mean_of_k")},
    }  # fmt: skip

    def __init__(self):
        super().__init__()
        self.num_samples = 0

    def update(
        self,
        pred_bklvnd: torch.Tensor,
        target_blvnd: torch.Tensor,
        last_bvnd: torch.Tensor,
        oracle_blvnd: torch.Tensor | None = None,
        other_blvnd: torch.Tensor | None = None,
        other_instruction_bklvnd: torch.Tensor | None = None,
    ) -> None:
        """Predicted maps (B, K, L, V, N, D) vs the truth (B, L, V, N, D); `last` is the last context map;
        `oracle` the ground-truth future tokens decoded recurrently from it; `other` another clip's true future
        tokens decoded from it; `other_instruction` the maps forecast under another clip's instruction."""
        b, k = pred_bklvnd.shape[:2]
        assert target_blvnd.shape == (b, *pred_bklvnd.shape[2:]), (
            f"target {tuple(target_blvnd.shape)} vs prediction {tuple(pred_bklvnd.shape)}"
        )
        target = target_blvnd.float()
        err = mse(pred_bklvnd, target[:, None])  # (B, K, L, V)
        best = err[:, :, -1].mean(-1).argmin(dim=1)  # (B,) lowest error at the last step, over views
        pick = pred_bklvnd[torch.arange(b), best]
        mean = pred_bklvnd.float().mean(dim=1)
        copy = last_bvnd[:, None].float().expand_as(target)
        values = {
            "mse": {"copy_last": mse(copy, target), "best_of_k": mse(pick, target), "mean_of_k": mse(mean, target),
                    "per_sample": err.mean(1)},
            "cosine": {"copy_last": cosine(copy, target), "best_of_k": cosine(pick, target),
                       "mean_of_k": cosine(mean, target), "per_sample": cosine(pred_bklvnd, target[:, None]).mean(1)},
        }  # fmt: skip
        if oracle_blvnd is not None:
            values["mse"]["decoded_gt_tokens"] = mse(oracle_blvnd, target)
            values["cosine"]["decoded_gt_tokens"] = cosine(oracle_blvnd, target)
        if other_blvnd is not None:
            values["mse"]["decoded_other_clip_tokens"] = mse(other_blvnd, target)
            values["cosine"]["decoded_other_clip_tokens"] = cosine(other_blvnd, target)
        if other_instruction_bklvnd is not None:
            wrong = other_instruction_bklvnd.float().mean(dim=1)
            values["mse"]["mean_of_k_other_instruction"] = mse(wrong, target)
            values["cosine"]["mean_of_k_other_instruction"] = cosine(wrong, target)
        self._add(values, self.count)
        self.count += b
        self.num_samples = k

    def update_tokens(self, pred_bklvd: torch.Tensor, target_blvd: torch.Tensor,
                      other_instruction_bklvd: torch.Tensor | None = None) -> None:  # fmt: skip
        """The forecast tokens (B, K, L, V, D), and those under another clip's instruction, against the true future
        tokens (B, L, V, D): MSE of the mean of K, for the clips the last `update` scored."""
        b = pred_bklvd.shape[0]
        assert target_blvd.shape == (b, *pred_bklvd.shape[2:]), (
            f"target {tuple(target_blvd.shape)} vs prediction {tuple(pred_bklvd.shape)}"
        )
        assert b <= self.count, "update_tokens scores the clips of the `update` before it"
        values = {"mean_of_k": pred_bklvd}
        if other_instruction_bklvd is not None:
            values["mean_of_k_other_instruction"] = other_instruction_bklvd
        target = target_blvd.float()
        self._add({"token_mse": {m: (v.float().mean(1) - target).pow(2).mean(-1) for m, v in values.items()}},
                  self.count - b)  # fmt: skip

    def summary(self) -> dict:
        if not self.count:
            raise ValueError("no clips were evaluated")
        length = self.scores("mse", "copy_last").shape[-1]
        out: dict = {"horizon": list(range(1, length + 1)), "num_clips": self.count, "num_samples": self.num_samples}
        for metric in dict.fromkeys(m for m, _ in self.rows):
            out[metric] = self.means(metric, METHODS)
        return out | self.flags()


RGB_METHODS = ("copy_last", "best_of_k", "mean_of_k", "per_sample", "truth_via_head")


class RGBMetrics(PerClipScores):
    """Forecasts as pictures: each map drawn by a DINO-to-RGB head and scored by PSNR (dB, per-frame mean) against
    the true frame, per horizon. `best_of_k` is the sample `ForecastMetrics` picks (lowest feature MSE at the last
    step); `mean_of_k` draws the mean map; `truth_via_head` draws the true future's features: the head's own ceiling,
    which no forecast drawn through it can pass. A forecast beats copy-last by more PSNR, beyond `Z` paired standard
    errors at every horizon (never from one clip)."""

    COMPARISONS = {"beats_copy_last": {"best_of_k": ("psnr", "best_of_k", "copy_last"),
                                       "mean_of_k": ("psnr", "mean_of_k", "copy_last")}}  # fmt: skip

    def __init__(self, head):
        super().__init__()
        self.head = head

    @torch.no_grad()
    def update(self, pred_bklvnd, target_blvnd, frames_blv3hw, last_bv3hw, grid_hw) -> dict[str, torch.Tensor]:
        """Predicted and true future maps, the true future frames and the last context frame (uint8); returns
        the pictures drawn (`samples` (B, K, L, V, 3, H, W), `truth_via_head` (B, L, V, 3, H, W)) and the best-of-K
        sample of each clip (`best` (B,))."""
        from deltatok.evaluate import psnr

        b, k = pred_bklvnd.shape[:2]
        samples = self.head.decode(pred_bklvnd, grid_hw).cpu()
        via_head = self.head.decode(target_blvnd, grid_hw).cpu()
        frames = frames_blv3hw.cpu()
        per_sample = psnr(samples, frames[:, None])  # (B, K, L, V)
        best = mse(pred_bklvnd, target_blvnd[:, None].float())[:, :, -1].mean(-1).argmin(dim=1).cpu()
        values = {
            "copy_last": psnr(last_bv3hw.cpu()[:, None].expand_as(frames), frames),
            "best_of_k": per_sample[torch.arange(b), best],
            "mean_of_k": psnr(self.head.decode(pred_bklvnd.float().mean(1), grid_hw).cpu(), frames),
            "per_sample": per_sample.mean(1),
            "truth_via_head": psnr(via_head, frames),
        }
        self._add({"psnr": values}, self.count)
        self.count += b
        return {"samples": samples, "truth_via_head": via_head, "best": best}

    def summary(self) -> dict:
        if not self.count:
            raise ValueError("no clips were evaluated")
        return self.means("psnr", RGB_METHODS) | self.flags()


def write_metrics(summary: dict, out_dir: str | Path, name: str = "metrics") -> tuple[Path, Path]:
    """`name.json` and `name.png` (MSE and cosine against the horizon, one line per method)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / f"{name}.json"
    json_path.write_text(json.dumps(summary, indent=2) + "\n")
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    styles = {"copy_last": "k--", "best_of_k": "C0-o", "mean_of_k": "C1-s", "per_sample": "C2:",
              "decoded_gt_tokens": "C3-.", "decoded_other_clip_tokens": "C4:",
              "mean_of_k_other_instruction": "C5-x"}  # fmt: skip
    labels = {"copy_last": "copy last", "best_of_k": f"best of {summary['num_samples']}",
              "mean_of_k": f"mean of {summary['num_samples']}", "per_sample": "single sample (avg)",
              "decoded_gt_tokens": "true tokens, decoded (ceiling)",
              "decoded_other_clip_tokens": "another clip's tokens, decoded",
              "mean_of_k_other_instruction": f"mean of {summary['num_samples']}, another instruction"}  # fmt: skip
    for ax, metric, ylabel in zip(
        axes, ("mse", "cosine"), ("feature MSE (lower is better)", "feature cosine"), strict=True
    ):
        for method in summary[metric]:
            ax.plot(summary["horizon"], summary[metric][method], styles[method], label=labels[method])
        ax.set_xlabel("horizon (future frame)")
        ax.set_ylabel(ylabel)
        ax.set_xticks(summary["horizon"])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"DeltaWorld forecast vs copy-last ({summary['num_clips']} clips)", fontsize=10)
    fig.tight_layout()
    png_path = out_dir / f"{name}.png"
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return json_path, png_path
