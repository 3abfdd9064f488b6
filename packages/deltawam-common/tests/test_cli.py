import json
from dataclasses import dataclass

import pytest
from deltawam_common.cli import run_cli
from deltawam_common.commands import parse_command
from deltawam_common.files import BadInput, read_json


def parse_then(fail):
    def parse(argv):
        if "--bad" in argv:
            raise ValueError("--steps must be > 0, got -1")
        return fail

    return parse


def _raise(error):
    def run():
        raise error

    return run


@pytest.mark.parametrize(
    "argv, command, code, line",
    [
        (["--bad"], None, 2, "prog: --steps must be > 0, got -1"),
        ([], _raise(BadInput("ckpt/config.json: no such file")), 1, "prog: ckpt/config.json: no such file"),
        ([], _raise(FileNotFoundError(2, "No such file or directory", "x.mp4")), 1,
         "prog: x.mp4: No such file or directory"),
        ([], _raise(RuntimeError("first line\n  second line")), 1, "prog: first line second line"),
        ([], _raise(TypeError("bad operand")), 1, "prog: TypeError: bad operand (unexpected: --debug shows where)"),
        ([], _raise(KeyboardInterrupt()), 130, "prog: interrupted"),
        ([], lambda: 3, 3, ""),
        ([], lambda: {"a": 1}, 0, ""),
    ],
)  # fmt: skip
def test_every_failure_is_one_line_and_its_exit_code(capsys, monkeypatch, argv, command, code, line):
    monkeypatch.delenv("DELTAWAM_DEBUG", raising=False)
    assert run_cli("prog", parse_then(command), argv) == code
    err = capsys.readouterr().err
    assert err.strip() == line and "Traceback" not in err


@pytest.mark.parametrize("how", ["flag", "env"])
def test_debug_shows_the_traceback_too(capsys, monkeypatch, how):
    argv = ["--debug"] if how == "flag" else []
    if how == "env":
        monkeypatch.setenv("DELTAWAM_DEBUG", "1")
    seen = []
    assert run_cli("prog", lambda a: seen.append(a) or _raise(RuntimeError("boom")), argv) == 1
    assert seen == [[]]  # --debug is the handler's, not the command's
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().endswith("prog: boom")


def test_files_name_themselves_when_they_cannot_be_read(tmp_path):
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"a": 1}))
    assert read_json(good) == {"a": 1}
    (tmp_path / "cut.json").write_text('{"a": ')
    for path, says in [(tmp_path / "none.json", "no such file"), (tmp_path / "cut.json", "not valid JSON"),
                       (tmp_path, "a folder")]:  # fmt: skip
        with pytest.raises(BadInput, match=f"{path}: {says}"):
            read_json(path)


def test_checks_refuse_what_is_not_a_finite_positive_number():
    from dataclasses import dataclass

    from deltawam_common.checks import require_non_negative, require_positive

    @dataclass
    class Config:
        hz: float = 10.0
        duration_s: float = 0.0

    require_positive(Config(), "hz")
    require_non_negative(Config(), "duration_s", "forever")
    for bad in (0.0, -1.0, float("nan"), float("inf"), True, "3"):
        with pytest.raises(ValueError, match=r"--hz must be a finite number > 0"):
            require_positive(Config(hz=bad), "hz")
    with pytest.raises(ValueError, match=r"safety: hz must be"):
        require_positive(Config(hz=-2.0), "hz", label=lambda f: f"safety: {f}")
    with pytest.raises(ValueError, match=r"--duration-s must be >= 0 \(0: forever\), got -1"):
        require_non_negative(Config(duration_s=-1), "duration_s", "forever")


@pytest.mark.parametrize("argv, code, shown", [
    (["data", "--help"], 0, "{data record, data bench}"),
    (["data"], 0, "{data record, data bench}"),
    (["data", "nonesuch"], 2, "{data record, data bench}"),
    (["nonesuch"], 2, "{demo, data record, data bench}"),
    (["--help"], 0, "{demo, data record, data bench}"),
])  # fmt: skip
def test_a_command_group_alone_shows_its_own_commands(capsys, argv, code, shown):
    @dataclass
    class Config:
        steps: int = 1

    commands = {name: (Config, print) for name in ("demo", "data record", "data bench")}
    try:
        exit_code = run_cli("prog", lambda args: parse_command("prog", commands, args), argv)
    except SystemExit as done:  # help: printed, exit 0
        exit_code = done.code
    assert exit_code == code
    printed = capsys.readouterr()
    assert f"usage: prog {shown}" in (printed.out if code == 0 else printed.err)
