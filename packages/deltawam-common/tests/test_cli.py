import json

import pytest
from deltawam_common.cli import run_cli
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
