import pytest
from action_dit import ActionDiTConfig, MemoryPartConfig, paper, tiny


def test_presets():
    p = paper()
    assert (p.depth, p.width, p.num_heads, p.horizon, p.action_dim) == (12, 768, 12, 16, 7)
    assert p.flow.num_steps == 10
    assert [(m.name, m.dim, m.max_tokens, m.num_cameras, m.required) for m in p.memory] == [
        ("patches", 768, 1024, 2, True),
        ("summary", 768, 6, 2, False),
        ("state", 9, 1, 1, False),
        ("actions", 7, 8, 1, False),
        ("text", 768, 64, 1, False),
    ]
    t = tiny()
    assert [m.name for m in t.memory] == [m.name for m in p.memory]
    assert (t.horizon, t.action_dim) == (p.horizon, p.action_dim)


def test_json_roundtrip():
    for cfg in (paper(), tiny()):
        again = ActionDiTConfig.from_json(cfg.to_json())
        assert again == cfg and isinstance(again.memory[0], MemoryPartConfig)
    with pytest.raises(ValueError, match="unknown ActionDiTConfig fields"):
        ActionDiTConfig.from_dict({**tiny().to_dict(), "colour": "red"})


def test_validation():
    part = MemoryPartConfig("x", dim=4, max_tokens=2)
    with pytest.raises(ValueError, match="memory needs at least one part"):
        ActionDiTConfig(memory=[])
    with pytest.raises(ValueError, match="unique"):
        ActionDiTConfig(memory=[part, part])
    with pytest.raises(ValueError, match="at least one memory part must be required"):
        ActionDiTConfig(memory=[MemoryPartConfig("x", dim=4, max_tokens=2, required=False)])
    with pytest.raises(ValueError, match="required memory part cannot have drop_prob"):
        ActionDiTConfig(memory=[MemoryPartConfig("x", dim=4, max_tokens=2, drop_prob=0.1)])
    with pytest.raises(ValueError, match="must be even"):
        ActionDiTConfig(width=36, num_heads=12, memory=[part])
    with pytest.raises(ValueError, match="identifier"):
        MemoryPartConfig("a b", dim=1, max_tokens=1)
