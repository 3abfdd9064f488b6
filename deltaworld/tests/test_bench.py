"""`deltaworld bench` at a tiny size: it runs every case in its own process and counts FLOPs that grow by the same
amount per added candidate (the scoring pass), which is what its arithmetic floor on the K=256 / K=1 ratio rests on.
No timing is asserted."""

from deltaworld.bench import run
from deltaworld.configs import BenchConfig
from deltaworld.configuration_deltaworld import DeltaWorldConfig


def test_bench_counts_flops_linear_in_the_candidates(capsys):
    config = BenchConfig(model=DeltaWorldConfig.tiny(), batch_size=2, num_frames=4, candidates=[1, 2, 3],
                         rollout_samples=[2], warmup=0, repeats=1, matmul_size=64, threads=1)  # fmt: skip
    rows = run(config)
    bom = {r["n"]: r["gflop"] for r in rows if r["case"] == "bom"}
    assert set(bom) == {1, 2, 3} and [r["case"] for r in rows].count("rollout") == 1
    per_candidate = bom[2] - bom[1]
    assert per_candidate > 0 and abs((bom[3] - bom[2]) - per_candidate) < 1e-9 * bom[3]
    assert all(r["ms"] > 0 and r["peak_mb"] > 0 and r["threads"] == 1 for r in rows)
    out = capsys.readouterr().out
    assert "K=3 costs" in out and "so 3x needs K=1 >=" in out
