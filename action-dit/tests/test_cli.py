import json
import runpy
import sys

import pytest
from action_dit import cli


def test_info_prints_counts_per_part(capsys):
    assert cli.main(["info", "--preset", "tiny", "--set", "depth=3"]) == 0
    out = capsys.readouterr().out
    assert "3 blocks x 64" in out
    for key in ("memory.patches", "memory.state", "blocks.adaLN", "blocks.cross_attn_kv", "total"):
        assert key in out
    assert cli.main(["info", "--preset", "paper", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["width"] == 768


def test_bench_runs_and_records(tmp_path, capsys):
    out = tmp_path / "bench.jsonl"
    argv = ["bench", "--preset", "tiny", "--patches", "8", "--summary", "2", "--history", "3", "--modes", "eager"]
    argv += ["--dtypes", "fp32,bf16", "--warmup", "1", "--iters", "2", "--out", str(out)]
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
    with pytest.raises(SystemExit):
        cli.main(["--version"])
    assert "action-dit 0.1.0" in capsys.readouterr().out


@pytest.mark.parametrize("argv, says", [
    (["info", "--preset", "nonesuch"], "unknown preset 'nonesuch'"),
    (["info", "--preset", "tiny", "--set", "depth=zero"], "override 'depth=zero'"),
    (["info", "--preset", "tiny", "--set", "nosuch=3"], "has no field 'nosuch'"),
])  # fmt: skip
def test_a_bad_preset_or_override_is_one_line_of_bad_usage(capsys, argv, says):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("action-dit: ") and says in err and len(err.splitlines()) == 1, err
