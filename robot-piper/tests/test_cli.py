import json
import os
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader
from robot_piper.cli import main, parse
from robot_piper.configs import ArmCommandConfig, MoveToConfig


def test_every_option_maps_to_a_config_field():
    argv = ["move-to", "--preset", "can0", "--joints", "1", "2", "3", "4", "5", "6", "--degrees", "--speed-pct", "20"]
    cfg, _ = parse(argv)
    assert isinstance(cfg, MoveToConfig) and cfg.robot == "piper" and cfg.channel == "can0"
    assert cfg.joints == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0) and cfg.degrees and cfg.speed_pct == 20
    record, _ = parse(["record", "--camera", "front=0", "--camera", "wrist=synthetic", "--output", "r.mcap"])
    assert record.camera == ("front=0", "wrist=synthetic") and record.joints == () and record.robot == "piper-sim"
    assert parse(["status"])[0] == ArmCommandConfig.sim()


@pytest.mark.parametrize("argv, says", [
    (["move-to", "--joints", "1", "2"], "--joints needs 6 values, got 2"),
    (["move-to"], "--joints needs 6 values, got 0"),
    (["record", "--joints", "1"], "--joints needs 6 values, got 1"),
    (["status", "--preset", "can1"], "unknown preset 'can1'"),
])  # fmt: skip
def test_a_wrong_joint_count_or_preset_is_one_line_of_bad_usage(capsys, argv, says):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"robot-piper: {says}" or says in err and len(err.splitlines()) == 1, err


def test_status_and_move_to_against_the_simulated_arm(capsys):
    assert main(["status", "--robot", "piper-sim"]) == 0
    out = capsys.readouterr().out
    assert "S-V1.8-8" in out and "joint6" in out
    gap_mm = float(out.split("end-pose feedback")[1].split("mm")[0])
    assert gap_mm < 0.5
    move = ["move-to", "--joints", "20", "30", "-30", "0", "10", "0", "--degrees", "--feedback-timeout-s", "0.5"]
    assert main(move) == 0
    reached = json.loads(capsys.readouterr().out.split("reached (deg):")[1])
    assert abs(reached[0] - 20) < 0.3 and abs(reached[4] - 10) < 0.3


def test_disable_warns_and_needs_confirmation_without_parking(capsys):
    assert main(["disable", "--no-park"]) == 2
    err = capsys.readouterr().err
    assert "FALLS" in err and "--yes" in err
    assert main(["disable", "--feedback-timeout-s", "0.5"]) == 0


def test_record_writes_an_mcap(tmp_path):
    out = tmp_path / "rec.mcap"
    assert (
        main(
            [
                "record",
                "--output",
                str(out),
                "--duration-s",
                "0.5",
                "--feedback-timeout-s",  # the simulated arm shares a loaded CPU with the test: its feedback lags
                "0.5",
                "--camera",
                "front=synthetic",
                "--joints",
                "0.1",
                "0.3",
                "-0.3",
                "0",
                "0",
                "0",
            ]
        )
        == 0
    )
    with out.open("rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert {"/piper/joint_state", "/tf", "/camera/front/compressed", "/piper/can/rx"} <= topics


def test_connection_failure_is_reported_not_raised(capsys):
    argv = [
        "status",
        "--robot",
        "piper",
        "--interface",
        "virtual",
        "--channel",
        "nobody-here",
        "--connect-timeout-s",
        "0.3",
    ]
    assert main(argv) == 1
    assert "no complete feedback" in capsys.readouterr().err


def test_a_served_simulated_arm_outlives_commands(capsys):
    # `robot-piper sim` in another process on udp_multicast; enable in one command, status in the next
    group = f"239.74.{os.getpid() % 250}.{(os.getpid() // 250) % 250 + 1}"
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "robot_piper.cli",
            "sim",
            "--interface",
            "udp_multicast",
            "--channel",
            group,
            "--sim-duration-s",
            "30",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert "simulated PiPER" in server.stdout.readline()
        real = ["--robot", "piper", "--interface", "udp_multicast", "--channel", group, "--feedback-timeout-s", "0.5"]
        assert main(["enable", *real]) == 0
        capsys.readouterr()
        assert main(["status", *real]) == 0
        out = capsys.readouterr().out
        assert out.count("True") >= 6  # still enabled: the state lives in the served arm, not in the command
    finally:
        server.terminate()
        server.wait(10)


@pytest.mark.parametrize("option, value", [("--max-speed-rad-s", "-1"), ("--speed-pct", "1000"),
                                           ("--feedback-timeout-s", "0")])  # fmt: skip
def test_a_bad_safety_setting_is_one_line_before_the_arm_is_touched(capsys, monkeypatch, option, value):
    from robot_piper import session

    opened = []
    monkeypatch.setattr(session.ArmSession, "__enter__", lambda self: opened.append(self) or self)
    code = main(["move-to", "--joints", "0.3", "0.5", "-0.5", "0", "0", "0", "--timeout-s", "3", option, value])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and "must be" in err, err
    assert opened == []  # refused while building the config: no session, no frame, nothing enabled


@pytest.mark.parametrize("command, option, value", [
    ("record", "--state-hz", "0"), ("record", "--camera-rate-hz", "0"), ("record", "--duration-s", "-1"),
    ("record", "--timeout-s", "nan"), ("sim", "--sim-duration-s", "-2"), ("status", "--connect-timeout-s", "0"),
])  # fmt: skip
def test_a_zero_rate_or_bad_duration_is_refused_as_usage(capsys, monkeypatch, command, option, value):
    from robot_piper import session

    opened = []
    monkeypatch.setattr(session.ArmSession, "__enter__", lambda self: opened.append(self) or self)
    code = main([command, option, value])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and option in err and "must be" in err, err
    assert opened == []


def test_sigterm_mid_motion_holds_the_arm_and_finalises_the_log(tmp_path):
    # as `timeout`, systemd or `docker stop` end a command: it must unwind like Ctrl-C, not die where it stands
    out = tmp_path / "rec.mcap"
    argv = [
        "record",
        "--output",
        str(out),
        "--duration-s",
        "60",
        "--max-speed-rad-s",
        "0.2",
        "--feedback-timeout-s",
        "0.5",
        "--joints",
        "1.5",
        "1.5",
        "-1.5",
        "0",
        "0",
        "0",
    ]  # fmt: skip  (a slow move: the signal lands mid-motion)
    proc = subprocess.Popen([sys.executable, "-m", "robot_piper.cli", *argv], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while (not out.exists() or out.stat().st_size < 200_000) and time.monotonic() < deadline:
            time.sleep(0.1)  # until the move is well under way (CAN frames reach the log)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == (
        "robot-piper record: interrupted (SIGTERM); the arm is held, the log (if any) finalised"
    )
    with out.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # finished: indexed, with its summary
        logs = [json.loads(m.data)["message"] for _, _, m in reader.iter_messages(topics=["/log"])]
        states = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/piper/joint_state"])]
    assert any("held: robot-piper: interrupted (SIGTERM)" in line for line in logs), logs
    assert states[-1]["position"][0] < 1.4  # stopped on the way, not run to the goal


def test_recover_salvages_a_log_that_a_kill_cut_off(tmp_path, capsys):
    killed, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    argv = ["record", "--output", str(killed), "--duration-s", "60", "--camera", "front=synthetic",
            "--feedback-timeout-s", "0.5"]  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-m", "robot_piper.cli", *argv], stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while (not killed.exists() or killed.stat().st_size < 600_000) and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        proc.kill()  # SIGKILL: no handler runs, the file ends wherever the writer was
        proc.wait(10)
    before = killed.read_bytes()
    with killed.open("rb") as f, pytest.raises(Exception):  # noqa: B017  (what a viewer meets: no summary to seek)
        list(make_reader(f).iter_messages())
    assert main(["recover", "--input", str(killed), "--output", str(fixed)]) == 0
    assert "cut off" in capsys.readouterr().out
    assert killed.read_bytes() == before  # the input is kept as it is
    with fixed.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        assert counts["/piper/can/rx"] > 1000 and counts["/camera/front/compressed"] > 0
        assert counts["/robot_description"] == 1 and {a.name for a in reader.iter_attachments()} == {"piper.urdf"}
        assert sum(1 for _ in reader.iter_messages()) == sum(counts.values())  # indexed: every message reads back
    assert fixed.stat().st_size > 0.5 * len(before)  # all but the unfinished chunk (256 KiB at most)


@pytest.mark.parametrize("content", [b"", b"not an mcap at all", None])
def test_recover_refuses_what_is_not_a_log_in_one_line(tmp_path, capsys, content):
    source = tmp_path / "in.mcap"
    if content is not None:
        source.write_bytes(content)
    assert main(["recover", "--input", str(source), "--output", str(tmp_path / "out.mcap")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"robot-piper: {source}: ") and "\n" not in err
    assert not (tmp_path / "out.mcap").exists() and not list(tmp_path.glob(".*partial"))
