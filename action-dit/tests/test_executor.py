import math

import numpy as np
import pytest
import torch
from action_dit import ChunkExecutor, ExecutorConfig


def chunk(value_base: float, h: int = 16, a: int = 7) -> torch.Tensor:
    """Chunk whose step i is value_base + i / 100 in every arm dimension (inside [-1, 1]); gripper = +0.3."""
    c = torch.full((h, a), value_base) + torch.arange(h)[:, None] / 100
    c[:, 6] = 0.3
    return c


def test_single_chunk_is_executed_as_is():
    ex = ChunkExecutor()
    assert ex.needs_query
    ex.add_chunk(chunk(0.1))
    for i in range(8):
        assert ex.weights() == [(i, 1.0)]
        act = ex.step()
        torch.testing.assert_close(act[:6], torch.full((6,), 0.1 + i / 100))
        assert act[6] == 1.0
        assert ex.needs_query == (i == 7)


def test_two_overlapping_chunks_hand_computed():
    # query every 8 of 16: from step 8 on, chunk A (queried at 0, age 8..15) overlaps chunk B (queried at 8, age 0..7)
    ex = ChunkExecutor(ExecutorConfig(horizon=16, query_every=8, decay=0.1))
    ex.add_chunk(chunk(0.1))
    for _ in range(8):
        ex.step()
    ex.add_chunk(chunk(-0.2))
    w_old = math.exp(-0.1 * 8) / (math.exp(-0.1 * 8) + 1.0)  # = 0.3100: older weighted down
    w_new = 1.0 / (math.exp(-0.1 * 8) + 1.0)  # = 0.6900
    assert abs(w_old - 0.31002551887238755) < 1e-12
    for j in range(8):
        (age_a, wa), (age_b, wb) = ex.weights()
        assert (age_a, age_b) == (8 + j, j)
        assert math.isclose(wa, w_old) and math.isclose(wb, w_new) and wb > wa
        act = ex.step()
        expected = w_old * (0.1 + (8 + j) / 100) + w_new * (-0.2 + j / 100)
        torch.testing.assert_close(act[:6], torch.full((6,), expected))
    # step 16: chunk A has expired; B (age 8) and the new C (age 0) overlap
    assert ex.needs_query
    ex.add_chunk(chunk(0.5))
    assert [a for a, _ in ex.weights()] == [8, 0]
    act = ex.step()
    torch.testing.assert_close(act[:6], torch.full((6,), w_old * (-0.2 + 8 / 100) + w_new * 0.5))


def test_four_overlaps_and_direction():
    ex = ChunkExecutor(horizon=16, query_every=4, decay=0.1)
    bases = [0.0, 0.1, 0.2, 0.3]
    for k, base in enumerate(bases):
        ex.add_chunk(chunk(base))
        for _ in range(4 if k < 3 else 0):
            ex.step()
    ages = [12, 8, 4, 0]
    raw = [math.exp(-0.1 * a) for a in ages]
    w = [r / sum(raw) for r in raw]
    assert [a for a, _ in ex.weights()] == ages
    assert all(math.isclose(x, y) for (_, x), y in zip(ex.weights(), w, strict=True))
    expected = sum(wi * (b + (12 - 4 * k) / 100) for k, (wi, b) in enumerate(zip(w, bases, strict=True)))
    torch.testing.assert_close(ex.step()[:6], torch.full((6,), expected))
    # the newest chunk dominates with decay > 0; the oldest with decay < 0 (ACT's convention); uniform at 0
    for decay, newest_wins in ((0.5, True), (-0.5, False)):
        e = ChunkExecutor(horizon=16, query_every=8, decay=decay)
        e.add_chunk(chunk(0.0))
        for _ in range(8):
            e.step()
        e.add_chunk(chunk(0.0) + 0.5)
        (_, w_old), (_, w_new) = e.weights()
        assert (w_new > w_old) == newest_wins
    e = ChunkExecutor(decay=0.0)
    e.add_chunk(chunk(0.0))
    for _ in range(8):
        e.step()
    e.add_chunk(chunk(0.0))
    assert [w for _, w in e.weights()] == [0.5, 0.5]


def test_no_ensembling_executes_the_newest_chunk():
    ex = ChunkExecutor(ensemble=False)
    ex.add_chunk(chunk(0.1))
    for _ in range(8):
        ex.step()
    ex.add_chunk(chunk(-0.4))
    torch.testing.assert_close(ex.step()[:6], torch.full((6,), -0.4))


def test_clip_and_gripper_threshold():
    ex = ChunkExecutor()
    c = torch.zeros(16, 7)
    c[0] = torch.tensor([1.7, -3.0, 0.2, -0.99, 1.0, -1.0, 0.01])
    c[1, 6] = -0.01
    c[2, 6] = 0.0
    ex.add_chunk(c)
    torch.testing.assert_close(ex.step(), torch.tensor([1.0, -1.0, 0.2, -0.99, 1.0, -1.0, 1.0]))
    assert ex.last_raw[0] == pytest.approx(1.7)
    assert ex.step()[6] == -1.0 and ex.step()[6] == -1.0  # 0 is not above the threshold: open


def test_ensemble_then_threshold_the_gripper():
    # old says close (+1), new says open (-0.6): 0.31 * 1 + 0.69 * (-0.6) = -0.104 -> open
    ex = ChunkExecutor()
    old, new = torch.zeros(16, 7), torch.zeros(16, 7)
    old[:, 6], new[:, 6] = 1.0, -0.6
    ex.add_chunk(old)
    for _ in range(8):
        ex.step()
    ex.add_chunk(new)
    assert ex.step()[6] == -1.0
    assert ex.last_raw[6] == pytest.approx(0.31002551887 - 0.68997448113 * 0.6)


def test_reset_between_episodes_and_history():
    ex = ChunkExecutor()
    calls = []

    def query():
        calls.append(ex.t)
        return chunk(0.1 * len(calls))

    for _ in range(20):
        ex(query)
    assert calls == [0, 8, 16]
    hist, mask = ex.history(8)
    assert hist.shape == (8, 7) and mask.all()
    ex.reset()
    assert ex.t == 0 and ex.needs_query and ex.weights() == [] and ex.last_raw is None
    with pytest.raises(RuntimeError, match="no chunk covers step 0"):
        ex.step()
    hist, mask = ex.history(8, action_dim=7)
    assert not mask.any() and hist.abs().sum() == 0
    ex(query)  # the new episode starts from its own first chunk only
    assert calls == [0, 8, 16, 0] and ex.weights() == [(1, 1.0)]
    hist, mask = ex.history(3)
    assert mask.tolist() == [False, False, True]
    torch.testing.assert_close(hist[2, :6], torch.full((6,), 0.4))


def test_numpy_in_numpy_out():
    ex = ChunkExecutor()
    ex.add_chunk(chunk(0.2).numpy())
    act = ex.step()
    assert isinstance(act, np.ndarray) and act.dtype == np.float32
    np.testing.assert_allclose(act, [0.2] * 6 + [1.0], rtol=1e-6)
    hist, mask = ex.history(2)
    assert isinstance(hist, np.ndarray) and mask.tolist() == [False, True]


def test_batched_chunks_and_errors():
    ex = ChunkExecutor()
    ex.add_chunk(torch.stack([chunk(0.1), chunk(-0.1)]))
    act = ex.step()
    assert act.shape == (2, 7)
    torch.testing.assert_close(act[:, 0], torch.tensor([0.1, -0.1]))
    with pytest.raises(ValueError, match="differs"):
        ex.add_chunk(chunk(0.0))
    with pytest.raises(ValueError, match="H = 16"):
        ChunkExecutor().add_chunk(torch.zeros(8, 7))
    with pytest.raises(ValueError, match="NaN"):
        ChunkExecutor().add_chunk(torch.full((16, 7), float("nan")))
    with pytest.raises(ValueError, match="query_every"):
        ExecutorConfig(horizon=16, query_every=17)
    ex = ChunkExecutor()
    ex.add_chunk(chunk(0.0))
    with pytest.raises(ValueError, match="already added"):
        ex.add_chunk(chunk(0.0))
