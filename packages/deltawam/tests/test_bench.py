"""`deltawam bench`: the tiny preset end to end (fresh case processes, JSON and markdown), the FLOP bookkeeping, the
arithmetic of the hand count against the reference figures, the goal verdicts, and the refusals of bad settings."""

import dataclasses
import json

import pytest
import torch
from action_dit import paper as dit_paper
from deltatok.configuration_deltatok import BackboneConfig, DeltaTokConfig
from deltawam.bench import bench
from deltawam.bench import flops as analytic
from deltawam.bench.query import STAGE_NAMES
from deltawam.bench.report import floors_at_the_best_rate, markdown, summary
from deltawam.configs import BenchConfig
from deltawam.configuration_deltawam import WAMConfig


@pytest.fixture(scope="module")
def tiny_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    config = dataclasses.replace(BenchConfig.tiny(), device="cpu", precisions=["fp32", "bf16"], out=str(out))
    result = bench(config)
    return result, out


@pytest.mark.slow
def test_tiny_bench_writes_every_case_with_flops_that_add_up(tiny_result):
    result, out = tiny_result
    saved = json.loads((out / "bench.json").read_text())
    assert saved["cases"] == result["cases"]
    assert [(r["precision"], r["mode"]) for r in saved["cases"]] == [("fp32", "eager"), ("bf16", "eager")]
    assert saved["config"]["model"]["resolution"] == WAMConfig.tiny().resolution  # the resolved config is kept
    for r in saved["cases"]:
        assert "error" not in r, r.get("traceback")
        assert r["chunk_shape"] == [1, 16, 7]
        f = r["flops"]
        assert set(f["counted"]) == set(STAGE_NAMES) == set(f["analytic"])
        for name in ("features", "tokenize", "rollout", "precompute", "sample"):
            assert f["counted"][name] > 0, name
        # the whole query is exactly its stages: nothing counted twice, nothing outside them
        assert sum(f["counted"].values()) == f["counted_chunk"]
        for name in STAGE_NAMES:  # the hand count agrees with the counter, stage by stage
            assert f["counted"][name] == pytest.approx(f["analytic"][name], rel=0.02, abs=1e3), name
        for name in (*STAGE_NAMES, "chunk"):
            t = r["latency_ms"][name]
            assert 0 < t["median_ms"] <= t["p90_ms"] and t["iters"] == 2
        assert r["floor_rate"]["dtype"] == r["matmul"]["dtype"]  # one case per dtype here: its own rate is the best
        assert r["floor_ms"] == pytest.approx(1e3 * f["counted_chunk"] / (r["matmul"]["tflop_s"] * 1e12))
        assert r["of_floor"] == pytest.approx(r["latency_ms"]["chunk"]["median_ms"] / r["floor_ms"])
        assert r["params"]["total"] == sum(v for k, v in r["params"].items() if k != "total")
        assert r["memory"]["peak_above_start_mb"] is not None and r["resident_weights_mb"] > 0
    assert saved["cases"][0]["matmul"]["dtype"] == "fp32" and saved["cases"][1]["matmul"]["dtype"] == "bf16"
    assert isinstance(saved["summary"]["reached"], bool) and saved["summary"]["best"] == "bf16 eager"
    table = (out / "bench.md").read_text()
    assert "| **chunk query** |" in table and "world rollout" in table and "goal (CPU, bf16" in table


def test_hand_count_matches_the_reference_arithmetic():
    """peers-and-protocols.md section 8: DINOv3 ViT-B/16 at 512 px is 215 GFLOP per view (24 N d^2 + 4 N^2 d per
    layer over 1029 tokens); the DiT's K/V projection of a 2 x 1029 + 12 token memory is 58.6 GFLOP."""
    one_view = analytic.backbone(BackboneConfig(), 1, 512)
    assert one_view / 1e9 == pytest.approx(215, rel=0.02)
    kv_only = dit_paper().depth * analytic.linear(2 * 1029 + 12, 768, 2 * 768)
    assert kv_only / 1e9 == pytest.approx(58.6, rel=0.01)
    # the tokenizer encoder at 512 px, per view: 1 + 2 x 1024 tokens through 12 blocks, attention included
    assert analytic.tokenizer_encoder(DeltaTokConfig(), 1, 1024) > analytic.backbone(BackboneConfig(), 1, 512)


def record(precision, median, floor, device="cpu", peak_mb=100.0):
    return {"precision": precision, "mode": "eager", "device": device, "floor_ms": floor, "of_floor": median / floor,
            "latency_ms": {"chunk": {"median_ms": median, "p90_ms": median}},
            "memory": {"peak_mb": peak_mb}, "resident_weights_mb": 0.0}  # fmt: skip


def test_every_floor_uses_the_best_rate_of_the_run_not_its_own_process():
    """The issue's case: bf16 eager's process measured 1.19 TFLOP/s, bf16 compile's 0.53; both floors at 1.19."""

    def case(mode, rate, median_ms):
        return {"precision": "bf16", "mode": mode, "device": "cpu", "flops": {"counted_chunk": int(2e12)},
                "matmul": {"dtype": "bf16", "tflop_s": rate}, "latency_ms": {"chunk": {"median_ms": median_ms}},
                "floor_ms": 1e3 * 2e12 / (rate * 1e12), "of_floor": 0.0}  # fmt: skip

    eager, compiled = case("eager", 1.19, 3730.0), case("compile", 0.53, 4380.0)
    floors_at_the_best_rate([eager, compiled])
    assert eager["floor_ms"] == compiled["floor_ms"] == pytest.approx(1e3 * 2 / 1.19)
    assert compiled["of_floor"] == pytest.approx(4380 / (2000 / 1.19))  # 2.61x, not the 1.16x its own rate gave
    assert compiled["floor_rate"] == {"tflop_s": 1.19, "dtype": "bf16", "measured_in": "bf16 eager"}
    assert compiled["matmul"]["tflop_s"] == 0.53  # its own measurement is kept
    verdict = summary([eager, compiled])
    assert not verdict["reached"] and verdict["best"] == "bf16 eager" and "bf16 eager" in verdict["goal"]


def test_goal_verdicts():
    cpu = summary([record("fp32", 100.0, 10.0), record("bf16", 30.0, 20.0)])
    assert cpu["reached"] and cpu["of_floor"] == pytest.approx(1.5)
    assert not summary([record("bf16", 50.0, 20.0)])["reached"]
    fast_but_big = record("bf16", 10.0, 1.0, "cuda", peak_mb=3000.0)
    assert not summary([fast_but_big])["reached"]
    small = record("bf16-weights", 15.0, 1.0, "cuda", peak_mb=1500.0)
    verdict = summary([fast_but_big, small])
    assert verdict["reached"] and verdict["best"] == "bf16-weights eager"
    assert "no bf16 case" in summary([record("fp32", 1.0, 1.0)])["verdict"]
    failed = {"precision": "bf16", "mode": "compile", "error": "RuntimeError: boom"}
    text = markdown({"machine": {"device_name": "x", "torch": "t"}, "date": "d", "cases": [failed],
                     "summary": summary([failed])})  # fmt: skip
    assert "failed: RuntimeError: boom" in text


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"precisions": ["fp16"]}, "unknown precision"),
        ({"precisions": ["bf16-weights"], "device": "cpu"}, "needs --device cuda"),
        ({"modes": ["jit"]}, "unknown mode"),
        ({"repeats": 0}, "repeats"),
    ],
)
def test_bad_settings_are_refused_before_anything_runs(changes, message, tmp_path):
    config = dataclasses.replace(BenchConfig.tiny(), out=str(tmp_path / "b"), **changes)
    with pytest.raises(ValueError, match=message):
        bench(config)
    assert not (tmp_path / "b").exists()


def test_cuda_asked_for_without_cuda_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # the same refusal on a machine that has one
    with pytest.raises(ValueError, match="no CUDA device"):
        bench(dataclasses.replace(BenchConfig.tiny(), device="cuda", out=str(tmp_path)))


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_tiny_bench_on_cuda(tmp_path):
    config = dataclasses.replace(BenchConfig.tiny(), device="cuda", precisions=["bf16-weights"], out=str(tmp_path),
                                 modes=["eager", "compile", "graph"])  # fmt: skip
    result = bench(config)
    assert [r["mode"] for r in result["cases"]] == ["eager", "compile", "graph"]
    for r in result["cases"]:
        assert r["device"].startswith("cuda") and r["memory"]["memory_measure"] == "torch.cuda.max_memory_allocated"
        assert r["memory"]["peak_mb"] >= r["resident_weights_mb"] > 0
        assert sum(r["flops"]["counted"].values()) == r["flops"]["counted_chunk"]
    assert "peak_gb" in result["summary"]


def test_peers_are_timed_beside_deltawam_and_one_that_cannot_be_built_says_why(tmp_path, capsys, monkeypatch):
    from deltawam.bench.peers import peers
    from huggingface_hub import constants

    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)  # no network, and no retries to learn it
    from deltawam.configs import PeersConfig

    config = dataclasses.replace(PeersConfig.tiny(), peers=["act", "smolvla"], repeats=1, out=str(tmp_path))
    result = peers(config)
    ours, act, smolvla = result["rows"]
    assert (ours["policy"], act["policy"], smolvla["policy"]) == ("deltawam", "act", "smolvla")
    assert ours["chunk"] == 16 and act["chunk"] == 100  # ACT's default chunk
    for r in (ours, act):
        assert r["median_ms"] > 0 and r["flops"] > 0 and r["params"] > 0
    assert act["params"] > 50e6 > ours["params"]  # ACT's default size (ResNet-18 and 512-wide transformer)
    assert "error" in smolvla  # its VLM's config lives on the Hub: offline, a row with the reason, not a crash
    saved = json.loads((tmp_path / "peers.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(result["rows"]))
    table = (tmp_path / "peers.md").read_text()
    assert "| ACT | " in table and "| SmolVLA | not built here:" in table and "| DeltaWAM | " in table
    assert table.strip() in capsys.readouterr().out


def test_batch_bench_times_batched_against_one_at_a_time(tmp_path):
    from deltawam.bench.batch import bench
    from deltawam.configs import BatchBenchConfig

    result = bench(BatchBenchConfig(batches=[1, 3], warmup=1, repeats=1, out=str(tmp_path)))
    assert [r["batch"] for r in result["rows"]] == [1, 3]
    assert all(r[mode]["median_ms"] > 0 for r in result["rows"] for mode in ("batched", "one_at_a_time"))
    table = (tmp_path / "batch.md").read_text()
    assert "| 3 |" in table and "speed-up" in table and (tmp_path / "batch.json").is_file()
    with pytest.raises(ValueError, match="--batches"):
        BatchBenchConfig(batches=[0])
