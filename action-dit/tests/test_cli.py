import json
import runpy
import sys

import pytest
from action_dit import cli


def test_info_prints_counts_per_part(capsys):
    assert cli.main(["info", "--preset", "tiny", "--model.depth", "3"]) == 0
    out = capsys.readouterr().out
    assert "3 blocks x 64" in out
    for key in ("memory.patches", "memory.state", "blocks.adaLN", "blocks.cross_attn_kv", "total"):
        assert key in out
    assert cli.main(["info", "--preset", "paper", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["width"] == 768


def test_bench_runs_and_records(tmp_path, capsys):
    out = tmp_path / "bench.jsonl"
    argv = ["bench", "--preset", "tiny", "--patches", "8", "--summary", "2", "--history", "3", "--modes", "eager"]
    argv += ["--dtypes", "fp32", "bf16", "--warmup", "1", "--iters", "2", "--out", str(out)]
    assert cli.main(argv) == 0
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert [(r["dtype"], r["cache"]) for r in records] == [
        ("fp32", True),
        ("fp32", False),
        ("bf16", True),
        ("bf16", False),
    ]
    cached, uncached = records[0], records[1]
    assert cached["memory_tokens"] == 2 * 8 + 2 * 2 + 1 + 3
    assert 0 < cached["flops_per_chunk"] < uncached["flops_per_chunk"]
    assert cached["median_ms"] > 0 and cached["iters"] == 2 and "device_name" in cached
    assert cached["memory_measure"]
    assert cached["model_config"]["width"] == 64 and cached["bench_config"]["patches"] == 8
    assert "| fp32 | eager |" in capsys.readouterr().out


def test_module_entry_points(capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["python -m action_dit.bench", "--help"])
    monkeypatch.delitem(sys.modules, "action_dit.bench")  # run it afresh as __main__
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_module("action_dit.bench", run_name="__main__", alter_sys=True)
    assert exit_info.value.code == 0
    assert "--no-uncached" in capsys.readouterr().out
    assert cli.main(["--version"]) == 0
    assert "action-dit 0.1.0" in capsys.readouterr().out


def test_every_field_is_an_option(capsys):
    argv = ["info", "--preset", "tiny", "--json", "--model.depth", "4", "--model.flow.time-sampling", "beta"]
    argv += ["--model.flow.beta-a", "2.5", "--model.memory.2.dim", "8", "--model.memory-time-periods", "0.1", "10"]
    assert cli.main(argv) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["depth"] == 4 and cfg["width"] == 64 and cfg["flow"]["time_sampling"] == "beta"
    assert cfg["flow"]["beta_a"] == 2.5 and cfg["memory"][2] == {**cfg["memory"][2], "name": "state", "dim": 8}
    assert cfg["memory_time_periods"] == [0.1, 10.0]


@pytest.mark.parametrize("argv, says", [
    (["info", "--preset", "nonesuch"], "unknown preset 'nonesuch'"),
    (["info", "--preset", "tiny", "--model.width", "66"], "not divisible by num_heads"),
    (["info", "--model.depth", "four"], "invalid literal for int"),
    (["bench", "--preset", "tiny", "--model.memory.0.dim", "0"], "dim must be >= 1"),
])  # fmt: skip
def test_a_bad_preset_or_field_is_one_line_of_bad_usage(capsys, argv, says):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("action-dit: ") and says in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize("argv", [["bench", "--modes", "slow"], ["info", "--nosuch"]])
def test_a_value_of_the_wrong_type_is_refused_by_the_parser(capsys, argv):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
