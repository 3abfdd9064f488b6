"""Every deltawam command given what a hostile user gives it: a non-zero exit, one last line naming the problem,
no traceback, and nothing that existed before changed."""

import hashlib
import shutil

import pytest
from deltawam import cli
from deltawam.configuration_deltawam import WAMConfig
from deltawam.modeling_deltawam import DeltaWAM


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad-input")
    good = DeltaWAM(WAMConfig.tiny()).save_pretrained(root / "good")
    cut = shutil.copytree(good, root / "cut")
    weights = (cut / "model.safetensors").read_bytes()
    (cut / "model.safetensors").write_bytes(weights[: len(weights) // 3])  # as a killed download leaves it
    garbage = shutil.copytree(good, root / "garbage")
    (garbage / "config.json").write_text('{"state_dim": 9, "cameras": [')
    (root / "a-file").write_text("not a folder")
    (root / "demo.hdf5").write_bytes(b"\x89HDF? no: just bytes " * 10)
    return root


def fingerprint(root) -> dict:
    return {p.relative_to(root): hashlib.sha256(p.read_bytes()).hexdigest() for p in root.rglob("*") if p.is_file()}


ROWS = [  # argv ({root} is the folder of bad inputs), exit code, what the line must say
    ("info --checkpoint {root}/missing", 1, "{root}/missing"),
    ("info --checkpoint {root}/garbage", 1, "{root}/garbage/config.json: not valid JSON"),
    ("eval --checkpoint {root}/cut --env builtin --trials 1 --workers 0 --device cpu --out-dir {root}/../eval-out",
     1, "{root}/cut/model.safetensors: not a whole safetensors file"),
    ("deploy --checkpoint {root}/garbage --duration-s 1 --log {root}/../deploy.mcap", 1, "not valid JSON"),
    ("deploy --checkpoint {root}/good --hz nan", 2, "--hz"),
    ("eval --checkpoint {root}/good --trials -3", 2, "--trials"),
    ("data record --episodes 1 --out {root}/a-file", 1, "{root}/a-file"),
    ("data convert-libero --sources {root}/demo.hdf5 --out {root}/../libero-out", 1, "{root}/demo.hdf5: not an HDF5"),
    ("train policy --preset nonesuch", 2, "unknown preset 'nonesuch'"),
    ("demo --episodes -5 --out {root}/../demo-out", 2, "--episodes must be >= 1, got -5"),
    ("demo --model.tokenizer {root}/good --out {root}/../demo-out", 2, "leave --model.tokenizer"),
    ("demo --model.state-dim 12 --out {root}/../demo-out", 2, "leave --model.state-dim unset, got 12"),
    ("demo --ablations --sweep 0 8 --out {root}/../demo-out", 2, "--sweep steps are 0..6 (the trained future steps)"),
    ("demo --model.backbone.model {root}/missing --out {root}/../demo-out", 1, "no DINOv3 folder at '{root}/missing'"),
]  # fmt: skip


@pytest.mark.parametrize("argv, code, says", ROWS, ids=[r[0].split(" --")[0] + f" [{i}]" for i, r in enumerate(ROWS)])
def test_a_bad_input_is_one_line_and_changes_nothing(inputs, capsys, monkeypatch, argv, code, says):
    monkeypatch.delenv("DELTAWAM_DEBUG", raising=False)
    before = fingerprint(inputs)
    assert cli.main(argv.format(root=inputs).split()) == code
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert last.startswith("deltawam: ") and says.format(root=inputs) in last, err[-2000:]
    assert "Traceback" not in err
    assert fingerprint(inputs) == before
