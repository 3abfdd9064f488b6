"""`deltawam info`: parameter counts of the paper preset on the meta device (nothing allocated, nothing downloaded)."""

import json

import torch
from action_dit import ActionDiT, paper
from deltawam.configs import InfoConfig
from deltawam.configuration_deltawam import WAMConfig
from deltawam.info import count, info, parameter_counts
from deltawam.modeling_deltawam import DeltaWAM


def test_paper_preset_counts_match_the_published_shapes():
    counts = count(WAMConfig.paper())
    parts = counts["parts"]
    assert parts["tokenizer"] == 170_380_320  # the official deltatok-kinetics layout (deltatok loads it strictly)
    assert parts["text"] == 109_628_544  # the T5-base encoder, embeddings tied
    assert 85e6 < parts["backbone"] < 87e6  # DINOv3 ViT-B/16
    assert 125e6 < parts["world"] < 131e6  # predictor 86M + FiLM generator (reference doc: about 128M)
    with torch.device("meta"):
        reference = ActionDiT(paper(), initialize=False)
    assert parts["dit"] == sum(p.numel() for p in reference.parameters())  # the paper's memory layout exactly
    assert counts["total"] == sum(parts.values())
    assert counts["trainable"] == {"world": parts["world"], "policy": parts["dit"] + 1}


def test_meta_counts_equal_a_built_model():
    built = parameter_counts(DeltaWAM(WAMConfig.tiny()))
    assert count(WAMConfig.tiny()) == built


def test_info_prints_the_comparison_with_the_paper_and_writes_json(tmp_path, capsys):
    result = info(InfoConfig(json_out=str(tmp_path / "info.json")))
    shown = capsys.readouterr().out
    assert "0.725B" in shown and "120.3M" in shown and "| dit |" in shown
    assert json.loads((tmp_path / "info.json").read_text())["parameters"] == result["parameters"]
    info(InfoConfig.tiny())
    assert "0.725B" not in capsys.readouterr().out  # the comparison is for the paper's architecture only


def test_decoded_future_ablation_adds_its_memory_part():
    base = count(WAMConfig.paper())["dit_parts"]
    decoded = count(WAMConfig.paper().replace(conditioning="decoded_future_dino"))["dit_parts"]
    assert "memory.future_dino" not in base and decoded["memory.future_dino"] > 0
