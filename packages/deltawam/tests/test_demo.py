"""`deltawam demo`: the stage bookkeeping (skip, refuse, resume) and one very small end-to-end run of every stage."""

import dataclasses
import importlib.util
import json
import shutil
import subprocess
from pathlib import Path

import pytest
from deltawam.demo.config import DemoConfig
from deltawam.demo.report import difference_interval, wilson
from deltawam.demo.run import Paths, cache_of, demo
from deltawam.demo.stages import MARKER, StageMismatch, run_stage, started_marker


def test_a_finished_stage_is_skipped_and_other_settings_are_refused(tmp_path):
    calls = []
    first = run_stage("s", tmp_path / "s", {"steps": 3, "sizes": (1, 2)}, lambda: calls.append(1) or {"x": 1})
    assert calls == [1] and not first["skipped"] and first["result"] == {"x": 1}
    again = run_stage("s", tmp_path / "s", {"steps": 3, "sizes": [1, 2]}, lambda: calls.append(2))
    assert calls == [1] and again["skipped"] and again["result"] == {"x": 1}
    with pytest.raises(StageMismatch, match="steps"):
        run_stage("s", tmp_path / "s", {"steps": 4, "sizes": [1, 2]}, lambda: calls.append(3))
    assert calls == [1]


def test_a_stage_made_from_a_stage_redone_since_is_refused(tmp_path):
    up = tmp_path / "up"
    with pytest.raises(RuntimeError, match="not a finished stage"):
        run_stage("down", tmp_path / "down", {}, lambda: "x", [up])
    run_stage("up", up, {}, lambda: "first")
    made = run_stage("down", tmp_path / "down", {}, lambda: "x", [up])
    assert made["upstream"] == {str(up): json.loads((up / MARKER).read_text())["finished"]}
    assert run_stage("down", tmp_path / "down", {}, lambda: "y", [up])["skipped"]
    record = json.loads((up / MARKER).read_text())
    (up / MARKER).write_text(json.dumps(record | {"finished": "later"}))  # redone
    with pytest.raises(StageMismatch, match=f"made from {up} as it was before"):
        run_stage("down", tmp_path / "down", {}, lambda: "z", [up])


def test_a_cache_is_named_after_when_its_stages_finished(tmp_path):
    """A redone tokenizer gets a fresh token cache instead of the old one's refusal."""
    up = tmp_path / "tokenizer"
    run_stage("tokenizer", up, {}, lambda: "first")
    first = cache_of(Paths(tmp_path), "world-tokens", [up])
    assert cache_of(Paths(tmp_path), "world-tokens", [up]) == first and Path(first).parent == tmp_path / "cache"
    record = json.loads((up / MARKER).read_text())
    (up / MARKER).write_text(json.dumps(record | {"finished": "later"}))  # redone
    assert cache_of(Paths(tmp_path), "world-tokens", [up]) != first


def test_a_stage_that_fails_leaves_no_marker_and_runs_again(tmp_path):
    def boom():
        (tmp_path / "s" / "partial").write_text("half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        run_stage("s", tmp_path / "s", {}, boom)
    assert not (tmp_path / "s" / MARKER).exists()
    record = run_stage("s", tmp_path / "s", {}, lambda: "ok")
    assert record["resumed"] and record["result"] == "ok"


def test_an_interrupted_stage_resumes_only_as_it_began(tmp_path):
    up, folder = tmp_path / "up", tmp_path / "eval"
    run_stage("up", up, {}, lambda: "first")

    def killed():
        (folder / "episodes.jsonl").write_text('{"trial": 0}\n')  # 1 of 50 episodes, then the process dies
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_stage("eval", folder, {"trials": 50}, killed, [up])
    with pytest.raises(StageMismatch, match="an interrupted 'eval' stage with other settings \\(trials\\)"):
        run_stage("eval", folder, {"trials": 20}, lambda: "mixed", [up])  # would count the old run's episode
    marker = json.loads((up / MARKER).read_text())
    (up / MARKER).write_text(json.dumps(marker | {"finished": "later"}))
    with pytest.raises(StageMismatch, match=f"an interrupted 'eval' stage made from {up} as it was before"):
        run_stage("eval", folder, {"trials": 50}, lambda: "stale", [up])
    (up / MARKER).write_text(json.dumps(marker))
    assert run_stage("eval", folder, {"trials": 50}, lambda: "ok", [up])["resumed"]
    assert not started_marker(folder).exists()  # a finished stage is judged by its stage.json alone
    shutil.rmtree(folder)  # deleted to start afresh: what it began with no longer binds
    assert run_stage("eval", folder, {"trials": 20}, lambda: "ok", [up])["result"] == "ok"


def test_a_stage_records_the_commit_that_ran_it(tmp_path):
    """A resumed run mixes stages made by several commits; each stage.json names its own."""
    record = run_stage("s", tmp_path / "s", {}, lambda: "ok")
    here = str(Path(__file__).parent)
    head = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
    changed = subprocess.run(["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
                             capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    assert record["commit"] == head.stdout.strip()[:12] + ("+" if changed else "")
    assert json.loads((tmp_path / "s" / MARKER).read_text())["commit"] == record["commit"]


def test_an_installed_copy_inside_another_checkout_names_no_commit(tmp_path):
    """A package installed into a project's .venv sits inside that project's checkout: its commit is not ours."""
    import deltawam.demo.stages as stages

    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    subprocess.run(["git", "-C", str(tmp_path), "-c", "user.name=u", "-c", "user.email=u@x", "commit", "-q",
                    "--allow-empty", "-m", "theirs"], check=True)  # fmt: skip
    installed = tmp_path / ".venv" / "deltawam" / "demo"
    installed.mkdir(parents=True)
    shutil.copy(stages.__file__, installed / "stages.py")
    spec = importlib.util.spec_from_file_location("installed_stages", installed / "stages.py")
    copy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(copy)
    assert copy.code_commit() is None


def test_wilson_interval():
    lo, hi = wilson(40, 50)
    assert 0.66 < lo < 0.8 < hi < 0.9
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0
    # Newcombe (1998), table II, example (a), method 10: 56/70 - 48/80
    assert difference_interval((56, 70), (48, 80)) == pytest.approx((0.0524, 0.3339), abs=1e-4)


@pytest.mark.slow
def test_tiny_demo_writes_the_report_resumes_and_adds_the_ablations(tmp_path, capsys):
    # First the main stages, policies and evaluations in spawned processes; then, on the same folder and in this
    # process (a spawned evaluation costs ~25 s of imports here), the seed replicas, robustness and the ablations.
    cfg = dataclasses.replace(DemoConfig.tiny(), out=str(tmp_path / "demo"), pretrain_backbone=True, robustness=())
    report = demo(dataclasses.replace(cfg, workers=2))
    for name in (
        "index.md",
        "results.json",
        "success.png",
        "curves.png",
        "prediction.png",
        "probe.png",
        "futures-rgb.png",
    ):
        assert (report / name).is_file() and (report / name).stat().st_size > 0, name
    results = json.loads((report / "results.json").read_text())
    assert set(results["success"]) == {"expert", "deltawam", "current-dino"}
    for name, r in results["success"].items():
        assert r["episodes"] == cfg.trials, name
        assert 0 <= r["successes"] <= r["episodes"]
        assert r["success_rate"] == r["successes"] / r["episodes"]
        assert sum(r["outcomes"].values()) == r["episodes"] and r["outcomes"].get("success", 0) == r["successes"]
    assert len(results["prediction"]["mse"]["copy_last"]) == cfg.model.max_future_steps
    trained = json.loads((tmp_path / "demo" / "policy" / "cycle-2" / "config.json").read_text())
    assert trained["p_oracle"] == cfg.policy_p_oracle == 0.0  # the DiT trains on random branches, as it acts
    first = json.loads((tmp_path / "demo" / "policy" / "config.json").read_text())
    assert trained["seed"] != first["seed"]  # the restart draws fresh batches, not the first cycle's again
    stages = {n: json.loads((tmp_path / "demo" / n / "stage.json").read_text())
              for n in ("policy", "policy-current-dino", "policy/cycle-2", "prediction")}  # fmt: skip
    settings = {n: s["settings"] for n, s in stages.items()}
    assert settings["policy"]["p_oracle"] == 0.0 and "p_oracle" not in settings["policy-current-dino"]
    expert = json.loads((tmp_path / "demo" / "eval" / "expert" / MARKER).read_text())
    assert expert["settings"]["turn"] == cfg.turn  # the expert scored is the one that recorded the data
    assert not list((tmp_path / "demo").rglob("*.started.json"))  # every stage finished, none left half-begun
    # each records the stages it reads as they finished: the forecast-reading policy its world, a restart its cycle
    made_from = {n: {Path(f).relative_to(tmp_path / "demo").as_posix() for f in s["upstream"]}
                 for n, s in stages.items()}  # fmt: skip
    assert made_from == {"policy": {"data/train", "backbone", "world"},
                         "policy-current-dino": {"data/train", "backbone"},
                         "policy/cycle-2": {"data/train", "backbone", "world", "policy"},
                         "prediction": {"world", "data/heldout", "rgb-head"}}  # fmt: skip
    videos = {p.name for p in (report / "videos").glob("*.mp4")}
    assert {"expert-0.mp4", "deltawam-0.mp4", "current-dino-0.mp4"} <= videos
    page = (report / "index.md").read_text()
    assert "reached" in page and "![success rates](success.png)" in page and "copy last" in page
    assert "## How the episodes ended" in page
    main_stages = {"backbone", "probe/random-init", "probe/backbone", "data/train", "data/heldout", "tokenizer",
                   "tokenizer-eval", "world", "policy", "policy/cycle-2", "policy-current-dino",
                   "policy-current-dino/cycle-2", "eval/expert", "eval/deltawam", "eval/current-dino", "rgb-head",
                   "prediction"}  # fmt: skip
    assert main_stages == set(results["stage_wall_s"]) == set(results["stage_commits"])
    assert len(set(results["stage_commits"].values())) == 1 and None not in results["stage_commits"].values()
    # the policies ran on the backbone this run pretrained, loaded as released DINOv3 weights are
    backbone = json.loads((tmp_path / "demo" / "policy" / "model" / "config.json").read_text())["backbone"]
    assert backbone["model"] == str(tmp_path / "demo" / "backbone" / "model") and not backbone["random_init"]
    assert set(results["backbone_probe"]) == {"random init", "policies' backbone"}
    assert set(results["tokenizer_heldout"]) == {"deltatok", "copy_previous", "other_pair_token"}
    assert "Vision only" in page and "DeltaTok on held-out pairs" in page and "pretrained inside this run" in page
    # the forecasts as pictures: a head trained on the recorded frames, scored on the held-out episodes
    assert results["rgb_head_heldout"]["held_out"] and results["rgb_head_heldout"]["frames"] == 4
    rgb = results["prediction"]["rgb"]
    assert len(rgb["truth_via_head"]) == len(rgb["copy_last"]) == cfg.model.max_future_steps
    assert "### As pictures" in page and "futures-rgb.png" in page
    # every goal with its verdict; the wall time one too, since this invocation ran every stage
    goals = results["goals"]
    assert set(goals) == {"deltawam_success", "deltawam_minus_current_dino", "deltatok_vs_copy_previous",
                          "other_pair_token_vs_own", "world_vs_copy_last", "world_vs_decoded_other_clip_tokens",
                          "wall_minutes"}  # fmt: skip
    assert goals["deltawam_success"]["measured"] == results["success"]["deltawam"]["success_rate"]
    tok = results["tokenizer_heldout"]
    assert goals["other_pair_token_vs_own"]["measured"] == tok["other_pair_token"]["mse"] / tok["deltatok"]["mse"]
    assert goals["wall_minutes"]["whole_run"]
    assert goals["wall_minutes"]["reached"] == (results["this_run"]["wall_s"] <= 20 * 60)
    assert "## Goals" in page and "not measured" not in page

    # --seeds 2, robustness and --ablations on the same folder: every finished stage is skipped, only the new ones run
    capsys.readouterr()
    cfg = dataclasses.replace(cfg, seeds=2, robustness=("lighting",), ablations=True, sweep_trials=1)
    demo(cfg)
    out = capsys.readouterr().out
    ran = sorted(line.split(":")[0] for line in out.splitlines() if line.startswith("[demo]") and ": running" in line)
    assert ran == ["[demo] eval current-dino-lighting", "[demo] eval current-dino-seed1",
                   "[demo] eval decoded-future-dino", "[demo] eval decoded-future-dino-seed1",
                   "[demo] eval deltawam-f0", "[demo] eval deltawam-lighting", "[demo] eval deltawam-seed1",
                   "[demo] policy (current-dino-seed1)", "[demo] policy (current-dino-seed1, cycle-2)",
                   "[demo] policy (decoded-future-dino)", "[demo] policy (decoded-future-dino, cycle-2)",
                   "[demo] policy (decoded-future-dino-seed1)", "[demo] policy (decoded-future-dino-seed1, cycle-2)",
                   "[demo] policy (deltawam-seed1)", "[demo] policy (deltawam-seed1, cycle-2)"]  # fmt: skip
    assert out.count("done before") == len(main_stages)
    results = json.loads((report / "results.json").read_text())
    assert main_stages | {"eval/deltawam-lighting", "eval/current-dino-lighting", "policy-seed1",
                          "policy-current-dino-seed1", "eval/deltawam-seed1",
                          "eval/current-dino-seed1"} <= set(results["stage_wall_s"])  # fmt: skip
    page = (report / "index.md").read_text()
    assert not results["goals"]["wall_minutes"]["whole_run"] and "not measured: this invocation skipped" in page
    assert not results["goals"]["wall_minutes"]["reached"]
    assert set(results["seeds"]) == {"deltawam", "current-dino", "decoded-future-dino"}  # the ablation has replicas too
    assert len(results["seeds"]["deltawam"]["rates"]) == 2
    assert results["seeds"]["deltawam"]["episodes"] == 2 * cfg.trials and "## Training seeds" in page
    # with several training seeds the success goals read their mean, not the first seed's rate
    assert results["goals"]["deltawam_success"]["measured"] == results["seeds"]["deltawam"]["mean"]
    gap = results["seeds"]["deltawam"]["mean"] - results["seeds"]["current-dino"]["mean"]
    assert results["goals"]["deltawam_minus_current_dino"]["measured"] == gap
    assert "the mean of 2 training seeds" in page.splitlines()[2]
    assert results["robustness"]["deltawam-lighting"]["episodes"] == 1 and "## Robustness" in page
    assert sorted(results["future_steps_sweep"]) == ["0", "6"]
    assert results["future_steps_sweep"]["0"]["episodes"] == 1  # sweep_trials
    main = results["success"]["deltawam"]  # the point at the trained steps is the main evaluation, reused
    assert {k: results["future_steps_sweep"]["6"][k] for k in ("successes", "episodes")} == {
        k: main[k] for k in ("successes", "episodes")
    }
    assert "decoded-future-dino" in results["success"]
    assert (report / "future_steps.png").stat().st_size > 0 and "future_steps.png" in (report / "index.md").read_text()

    (tmp_path / "demo" / "eval" / "deltawam" / MARKER).unlink()  # as if killed before the stage finished
    capsys.readouterr()
    demo(cfg)
    out = capsys.readouterr().out
    assert "eval deltawam: resuming" in out and "world: done before" in out

    with pytest.raises(StageMismatch, match="steps"):  # a finished folder is never mixed with other settings
        demo(dataclasses.replace(cfg, policy_steps=cfg.policy_steps + 1))

    # how the policies act is a setting of their evaluations, not of their training: none is retrained for it
    capsys.readouterr()
    acting = dataclasses.replace(cfg.model, futures=cfg.model.futures + 1)
    with pytest.raises(StageMismatch, match="eval deltawam.*futures"):
        demo(dataclasses.replace(cfg, model=acting))
    out = capsys.readouterr().out
    assert "policy (deltawam, cycle-2): done before" in out and ": running" not in out

    # a stage redone upstream is never read through the stale work below it: the forecast-reading policy records
    # when its world finished, the world when its tokenizer did (the current-DINO policy reads neither)
    def retrained(stage: str) -> str:
        marker = tmp_path / "demo" / stage / MARKER
        record = json.loads(marker.read_text())
        marker.write_text(json.dumps(record | {"finished": "later"}))
        return json.dumps(record)

    before = retrained("world")
    with pytest.raises(StageMismatch, match=r"'policy \(deltawam\)' stage made from \S+/world as it was before"):
        demo(cfg)
    (tmp_path / "demo" / "world" / MARKER).write_text(before)
    retrained("tokenizer")
    shutil.rmtree(tmp_path / "demo" / "tokenizer-eval")  # its own check would refuse first
    with pytest.raises(StageMismatch, match=r"'world' stage made from \S+/tokenizer as it was before"):
        demo(cfg)


def test_with_several_training_seeds_the_goals_read_their_mean():
    from deltawam.demo.report import goal_lines, goals, outcome_lines, seed_table, verdict

    run = lambda k: {"successes": k, "episodes": 50, "success_rate": k / 50}  # noqa: E731
    runs = {"deltawam": run(48), "deltawam-seed1": run(20), "deltawam-seed2": run(50),
            "current-dino": run(30), "current-dino-seed1": run(45), "current-dino-seed2": run(45)}  # fmt: skip
    policies = {k: v for k, v in runs.items() if "-seed" not in k}
    pred = {"mse": {"mean_of_k": [0.5], "best_of_k": [0.4], "copy_last": [1.0]},
            "beats_copy_last": {"mse_best_of_k": True, "mse_mean_of_k": True}}  # fmt: skip
    one = goals(policies, {}, pred, {}, {"wall_s": 60.0}, fresh=True)
    assert one["deltawam_success"]["reached"] and one["deltawam_minus_current_dino"]["reached"]  # seed 0: 96% vs 60%
    three = goals(policies, seed_table(runs, 3), pred, {}, {"wall_s": 60.0}, fresh=True)
    success, gap = three["deltawam_success"], three["deltawam_minus_current_dino"]
    assert abs(success["measured"] - 118 / 150) < 1e-12 and not success["reached"]
    assert "the mean of 3 training seeds" in success["goal"]
    assert abs(gap["measured"] - (118 - 120) / 150) < 1e-12 and not gap["reached"]  # the ordering fails on the means
    assert gap["interval95"] == difference_interval((118, 150), (120, 150))  # pooled: well inside the draw
    assert "| DeltaWAM - current DINO only | -1.3% (95%: -10.5% to +7.8%) |" in "\n".join(goal_lines(three))
    assert three["world_vs_copy_last"]["reached"]  # by two standard errors, as deltaworld's flags say
    pred["beats_copy_last"]["mse_mean_of_k"] = False  # ahead of copy-last, but inside the noise at some horizon
    assert not goals(policies, {}, pred, {}, {"wall_s": 60.0}, fresh=True)["world_vs_copy_last"]["reached"]
    assert "| DeltaWAM success rate | 78.7% |" in "\n".join(goal_lines(three))
    page_line = verdict(policies, seed_table(runs, 3), success, object_state=False)
    assert "not reached" in page_line and "(96%, 40%, 100%) = 79%, pooled 118/150" in page_line
    assert "reached: 48/50 = 96%" in verdict(policies, {}, one["deltawam_success"], object_state=False)
    exact = {"deltawam": run(20), "deltawam-seed1": run(50), "deltawam-seed2": run(50)}  # a mean of exactly 80%
    assert goals(exact, seed_table(exact, 3), pred, {}, {"wall_s": 60.0}, True)["deltawam_success"]["reached"]
    # a stage finished before outcomes were recorded has none: the table shows what the others have
    policies["deltawam"]["outcomes"] = {"success": 48, "wrong pad": 2}
    assert outcome_lines(policies)[2:] == ["| policy | success | wrong pad |", "|---|---|---|",
                                           "| DeltaWAM (delta tokens) | 48 | 2 |",
                                           "| current DINO only | 0 | 0 |", ""]  # fmt: skip


def test_the_demo_text_encoder_reads_the_target_colour_as_one_word():
    """Every built-in instruction fits `max_length` whole, and the pad it names is one token, the instructions' only
    difference: the DiT reads the colour from one position instead of reassembling it from letters."""
    from deltawam.demo.config import demo_model
    from deltawam.parts import build_text_encoder
    from deltawam_envs.pickplace import PAD_COLORS, PHRASES

    model = demo_model()
    encoder = build_text_encoder(model.text, model.world_config.text_dim)
    for phrase in PHRASES:
        ids = [encoder.tokenizer(phrase.format(c)).input_ids for c in PAD_COLORS]
        assert all(len(i) == len(ids[0]) <= model.text.max_length for i in ids)
        differ = [k for k in range(len(ids[0])) if len({i[k] for i in ids}) > 1]
        assert len(differ) == 1 and len({i[differ[0]] for i in ids}) == len(PAD_COLORS)
        tokens, _ = encoder([phrase.format(c) for c in PAD_COLORS])
        assert (tokens[0] - tokens[1]).abs().max() > 1e-3  # the encoder's output tells them apart too


def test_success_counts_each_episode_once_and_errors_as_failures(tmp_path):
    from deltawam.demo.run import summary_success

    rows = [
        {"key": "a", "status": "error", "success": False, "steps": 0},
        {"key": "b", "status": "ok", "success": True, "outcome": "success", "steps": 40},
        {"key": "a", "status": "ok", "success": True, "outcome": "success", "steps": 60},  # retried: the last counts
        {"key": "c", "status": "error", "success": False, "steps": 3},
    ]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    result = summary_success(tmp_path)
    assert result == {"successes": 2, "episodes": 3, "errors": 1, "success_rate": 2 / 3, "mean_steps": 50.0,
                      "outcomes": {"success": 2, "error": 1}}  # fmt: skip
    (tmp_path / "episodes.jsonl").write_text("")
    with pytest.raises(RuntimeError, match="no episode"):
        summary_success(tmp_path)


def test_the_seed_table_gives_each_seed_their_mean_and_the_pooled_interval():
    from deltawam.demo.report import seed_lines, seed_table

    run = lambda k, n: {"successes": k, "episodes": n, "success_rate": k / n}  # noqa: E731
    runs = {"expert": run(10, 10), "deltawam": run(8, 10), "deltawam-seed1": run(6, 10), "current-dino": run(4, 10),
            "current-dino-seed1": run(2, 10)}  # fmt: skip
    assert seed_table(runs, 1) == {}
    table = seed_table(runs, 2)
    assert set(table) == {"deltawam", "current-dino"}
    assert table["deltawam"]["rates"] == [0.8, 0.6] and abs(table["deltawam"]["mean"] - 0.7) < 1e-9
    assert (table["current-dino"]["successes"], table["current-dino"]["episodes"]) == (6, 20)
    assert abs(table["deltawam"]["std"] - 0.1414) < 1e-3
    assert table["deltawam"]["pooled_wilson95"] == wilson(14, 20)
    assert "| 80% | 60% | 70% +- 14% | 14/20 |" in "\n".join(seed_lines(table))
    with pytest.raises(ValueError, match="seeds"):
        DemoConfig.tiny().__class__(seeds=0, model=DemoConfig.tiny().model)
