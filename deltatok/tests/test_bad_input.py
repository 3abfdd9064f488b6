"""deltatok's commands given what a hostile user gives them: a non-zero exit, one last line naming the problem, no
traceback, and nothing that existed before changed."""

import hashlib
import shutil

import pytest
from deltatok.cli import main

from deltatok import DeltaTok, DeltaTokConfig

TINY = "--backbone.random-init --backbone.hidden-size 64 --backbone.num-layers 2 --backbone.num-heads 2 " \
       "--backbone.intermediate-size 128"  # fmt: skip


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad-input")
    good = root / "good"
    DeltaTok(DeltaTokConfig.tiny()).save_pretrained(good)
    cut = shutil.copytree(good, root / "cut")
    weights = (cut / "model.safetensors").read_bytes()
    (cut / "model.safetensors").write_bytes(weights[: len(weights) // 2])
    garbage = shutil.copytree(good, root / "garbage")
    (garbage / "config.json").write_text('{"hidden_size": 64,')
    (root / "clip.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42 and then nothing")
    return root


def fingerprint(root) -> dict:
    return {p.relative_to(root): hashlib.sha256(p.read_bytes()).hexdigest() for p in root.rglob("*") if p.is_file()}


ROWS = [  # argv ({root}: the folder of bad inputs), exit code, what the last line must say
    ("train --preset tiny --data.source {root}/missing --out {root}/../o", 1, "{root}/missing does not exist"),
    ("reconstruct --video {root}/clip.mp4 --tokenizer {root}/good " + TINY + " --resolution 32 --out {root}/../r",
     1, "{root}/clip.mp4"),
    ("reconstruct --video {root}/clip.mp4 --tokenizer {root}/cut " + TINY + " --resolution 32 --out {root}/../r",
     1, "{root}/cut/model.safetensors: not a whole safetensors file"),
    ("reconstruct --video {root}/clip.mp4 --tokenizer {root}/garbage " + TINY + " --resolution 32 --out {root}/../r",
     1, "{root}/garbage/config.json: not valid JSON"),
    ("eval --tokenizer {root}/good --preset huge", 2, "unknown preset 'huge'"),
    ("fly", 2, "usage: deltatok"),
]  # fmt: skip


@pytest.mark.parametrize("argv, code, says", ROWS, ids=[f"{r[0].split()[0]} [{i}]" for i, r in enumerate(ROWS)])
def test_a_bad_input_is_one_line_and_changes_nothing(inputs, capsys, monkeypatch, argv, code, says):
    monkeypatch.delenv("DELTAWAM_DEBUG", raising=False)
    before = fingerprint(inputs)
    assert main(argv.format(root=inputs).split()) == code
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert last.startswith("deltatok: ") and says.format(root=inputs) in last, err[-2000:]
    assert "Traceback" not in err
    assert fingerprint(inputs) == before
