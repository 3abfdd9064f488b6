"""`./run gpu-check`: its plan, its refusal to measure nothing, and its report."""

import sys
from pathlib import Path

import torch
from deltawam.cli import main
from deltawam.gpu_check import GpuCheckConfig, Step, gpu_check, plan, report, run_step

ROOT = Path(__file__).resolve().parents[3]


def test_without_cuda_it_says_so_and_prints_its_plan(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert gpu_check(GpuCheckConfig(out=str(tmp_path / "docs"))) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("gpu-check: no CUDA device here")
    for name in ("CUDA tests", "deltawam bench", "deltaworld bench", "action-dit bench", "deltatok bench"):
        assert name in out, name
    assert not (tmp_path / "docs").exists()  # nothing measured, nothing written


def test_dry_run_through_the_cli_runs_nothing(capsys, tmp_path):
    assert main(["gpu-check", "--dry-run", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "--precisions fp32 bf16 bf16-weights --modes eager compile" in out and "--modes graph" in out
    assert not any(tmp_path.iterdir())


def test_every_step_parses_with_its_command_so_no_window_is_lost_to_a_renamed_option():
    from action_dit.cli import parse as action_dit_parse
    from deltatok.cli import parse as deltatok_parse
    from deltawam.cli import parse as deltawam_parse
    from deltaworld.cli import parse as deltaworld_parse

    parsers = {"deltawam": deltawam_parse, "deltaworld": deltaworld_parse, "deltatok": deltatok_parse,
               "action-dit": action_dit_parse}  # fmt: skip
    steps = plan(Path("runs/gpu-check"))
    assert sum(step.timeout_s for step in steps) <= 8 * 60  # the window's share after the install
    for step in steps:
        if step.argv[1:3] == ("-m", "pytest"):
            assert all((ROOT / p).is_dir() for p in step.argv if p.endswith("/tests")), step
        else:
            config = parsers[step.argv[0]](list(step.argv[1:]))
            config = config[0] if isinstance(config, tuple) else config
            assert "cuda" in str(config.device), step


def test_a_failing_or_slow_step_is_reported_and_the_report_keeps_the_tables(tmp_path):
    ok = run_step(Step("prints a table", (sys.executable, "-c", "print('| a | b |'); print('noise')"), 30))
    slow = run_step(Step("sleeps", (sys.executable, "-c", "import time; time.sleep(5)"), 1))
    missing = run_step(Step("absent", ("no-such-command-here",), 5))
    assert (ok["rc"], ok["tables"]) == (0, ["| a | b |"])
    assert slow["rc"] == "timeout" and missing["rc"] == "not run"
    page = report({"date": "2026-12-17", "gpu": "H100"}, [ok, slow, missing])
    assert "| prints a table | ok |" in page and "| sleeps | timeout |" in page and "| a | b |" in page
