import can
import numpy as np
from robot_piper import codec
from robot_piper.driver import PiperDriver

N = 12_000


def _random_frames(rng):
    ids = np.array(sorted(codec.KNOWN_IDS) + [0x000, 0x123, 0x7FF, 0x3A1])
    for i in range(N):
        can_id = int(rng.choice(ids))
        length = int(rng.integers(0, 9)) if i % 3 else 8  # a third full-length, the rest truncated or empty
        yield can_id, bytes(rng.integers(0, 256, length, dtype=np.uint8))


def test_decoders_never_raise_anything_but_decode_error():
    rng = np.random.default_rng(1)
    ok = bad = 0
    for can_id, data in _random_frames(rng):
        try:
            codec.decode_frame(can_id, data)
            ok += 1
        except codec.DecodeError:
            bad += 1
    assert ok + bad == N
    assert ok > 1000 and bad > 1000  # both paths exercised


class _NullBus(can.BusABC):
    def __init__(self):
        super().__init__(channel="null")

    def send(self, msg, timeout=None):
        pass

    def _recv_internal(self, timeout):
        return None, False


def test_driver_counts_every_fuzzed_frame():
    rng = np.random.default_rng(2)
    driver = PiperDriver(_NullBus())
    n_error = 0
    for i, (can_id, data) in enumerate(_random_frames(rng)):
        is_error = i % 97 == 0
        n_error += is_error
        extended = i % 89 == 0
        driver._on_rx(can.Message(arbitration_id=can_id, data=data, is_error_frame=is_error, is_extended_id=extended))
    c = driver.state.counters
    assert c.frames == N
    assert c.error_frames == n_error
    assert c.decoded + c.undecodable + c.unknown_id + c.error_frames == N
    assert c.undecodable > 0 and c.unknown_id > 0 and c.decoded > 0
    driver.snapshot()  # the state stays readable whatever arrived
