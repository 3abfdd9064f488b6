import math

import numpy as np
import pytest
from robot_piper import codec


def test_joint_target_known_bytes():
    # 90 degrees = 90000 millidegrees = 0x00015F90; -45 degrees = 0xFFFF5038, big-endian int32 pairs
    f = codec.JointTarget(0, (math.pi / 2, -math.pi / 4))
    assert f.can_id == 0x155
    assert f.encode() == bytes.fromhex("00015f90ffff5038")
    assert [t.can_id for t in codec.joint_targets(np.zeros(6))] == [0x155, 0x156, 0x157]


def test_known_bytes_of_every_command():
    assert codec.MotorEnable(7, True).encode() == bytes.fromhex("0702000000000000")
    assert codec.MotorEnable(7, False).encode() == bytes.fromhex("0701000000000000")
    assert codec.ModeCtrl(0x01, 0x01, 100, 0x00).encode() == bytes.fromhex("0101640000000000")
    assert codec.MotionCtrl(codec.EStop.QUICK_STOP).encode() == bytes.fromhex("0100000000000000")
    assert codec.MotionCtrl(codec.EStop.RESUME).encode() == bytes.fromhex("0200000000000000")
    # 50 mm = 50000 um = 0xC350; effort 1 N*m = 1000 = 0x03E8; code 0x01
    assert codec.GripperCtrl(0.05, 1.0, 0x01).encode() == bytes.fromhex("0000c35003e80100")
    assert codec.GripperCtrl(0.0, 0.0, 0x00, set_zero=True).encode()[7] == 0xAE
    assert codec.FirmwareQuery().encode() == bytes.fromhex("0100000000000000")
    assert codec.LimitQuery(3, 0x01).encode() == bytes.fromhex("0301000000000000")
    # X 0.1 m = 100000 um, Y -0.2 m
    xyz = codec.cartesian_targets((0.1, -0.2, 0.3), (0.0, math.pi / 2, 0.0))
    assert [f.can_id for f in xyz] == [0x152, 0x153, 0x154]
    assert xyz[0].encode() == bytes.fromhex("000186a0fffcf2c0")
    assert xyz[2].encode()[:4] == (90000).to_bytes(4, "big", signed=True)


def test_known_bytes_of_feedback_captures():
    # idle 0x2A1 capture from the reference: CAN control, normal, MOVE P
    s = codec.decode_frame(0x2A1, bytes.fromhex("0100010000000000"))
    assert (s.ctrl_mode, s.arm_status, s.mode_feed, s.is_error) == (1, 0, 1, False)
    # idle 0x261 capture: 48.0 V, 25 C, 25 C, enabled
    m = codec.decode_frame(0x261, bytes.fromhex("01e0001919400000"))
    assert (m.joint, m.voltage_v, m.driver_temp_c, m.motor_temp_c, m.enabled) == (0, 48.0, 25, 25, True)
    j = codec.decode_frame(0x2A6, bytes.fromhex("00015f90ffff5038"))
    assert j.pair == 1 and j.values == pytest.approx((math.pi / 2, -math.pi / 4))
    # zero-pose flange of the SDK's DH: X 56.128 mm = 56128 um; pair 1 = Z 213.266 mm, RX 0; pair 2 = RY 85 deg, RZ 0
    x = codec.decode_frame(0x2A2, (56128).to_bytes(4, "big") + bytes(4))
    assert x.pair == 0 and x.values == pytest.approx((0.056128, 0.0))
    assert codec.EndPoseFeedback(2, (math.radians(85.0), 0.0)).encode() == bytes.fromhex("00014c0800000000")
    g = codec.decode_frame(0x2A8, bytes.fromhex("0000c35003e84000"))
    assert g.opening_m == pytest.approx(0.05) and g.effort_nm == pytest.approx(1.0) and g.enabled
    h = codec.decode_frame(0x253, bytes.fromhex("03e8fc1800000bb8"))
    assert (h.joint, h.speed_rad_s, h.current_a, h.position_rad) == (2, 1.0, -1.0, 3.0)
    lim = codec.decode_frame(
        0x473,
        bytes.fromhex("01")
        + (1500).to_bytes(2, "big")
        + (-1500).to_bytes(2, "big", signed=True)
        + (3000).to_bytes(2, "big")
        + b"\0",
    )
    assert lim.motor == 1 and math.degrees(lim.max_angle_rad) == pytest.approx(150.0)
    assert lim.max_speed_rad_s == pytest.approx(3.0)


def test_status_error_bits():
    s = codec.ArmStatus(1, 0, 1, 0, 0, 0, (1 << 9) | (1 << 4))
    assert s.joint_limit_exceeded == (False, True, False, False, False, False)
    assert s.joint_comm_error == (False, False, False, False, True, False)
    assert s.is_error
    assert codec.ArmStatus(arm_status=4).status_name == "target angle exceeds limit"


ROUND_TRIP = [
    codec.MotionCtrl(codec.EStop.QUICK_STOP, 3, 2),
    codec.ModeCtrl(1, 1, 37, 0xAD, 3, 1),
    codec.CartesianTarget(1, (0.123456, -1.2345)),
    codec.JointTarget(2, (-1.0, 2.5)),
    codec.GripperCtrl(0.0321, 2.5, 0x03, True),
    codec.MotorEnable(4, False),
    codec.LimitQuery(6, 0x02),
    codec.ArmStatus(1, 4, 1, 0, 1, 7, 0x2301),
    codec.EndPoseFeedback(0, (0.05612, -0.3)),
    codec.EndPoseFeedback(2, (1.4, -3.1)),
    codec.JointFeedback(1, (-2.9, 1.7)),
    codec.GripperFeedback(0.07, -0.5, 0xC1),
    codec.MotorHighSpeed(5, -2.5, 1.25, -3.0),
    codec.MotorLowSpeed(3, 47.9, -5, 60, 0x41, 1.234),
    codec.LimitReply(2, 3.14, 0.0, 3.0),
    codec.FirmwareChunk(b"S-V1.8-8"),
]


@pytest.mark.parametrize("frame", ROUND_TRIP, ids=lambda f: type(f).__name__)
def test_round_trip(frame):
    data = frame.encode()
    assert len(data) == codec.DLC
    back = codec.decode_frame(frame.can_id, data)
    assert type(back) is type(frame)
    for name, value in vars(frame).items():
        got = getattr(back, name)
        if isinstance(value, tuple):
            np.testing.assert_allclose(got, value, atol=2e-5)
        elif isinstance(value, float):
            assert got == pytest.approx(value, abs=2e-3)
        else:
            assert got == value


def test_joint_quantisation_is_one_millidegree():
    q = 0.7123456
    back = codec.decode_frame(0x2A5, codec.JointFeedback(0, (q, -q)).encode()).values
    assert abs(back[0] - q) <= math.radians(0.0005) + 1e-12


@pytest.mark.parametrize(
    ("can_id", "data"),
    [
        (0x2A5, b"\x00" * 3),  # truncated
        (0x2A5, (400_000).to_bytes(4, "big") + b"\0" * 4),  # 400 degrees: the SDK drops it
        (0x2A2, (2_000_000).to_bytes(4, "big") + b"\0" * 4),  # 2 m
        (0x2A8, (200_000).to_bytes(4, "big") + b"\0" * 4),  # 200 mm gripper
        (0x471, bytes([7, 9, 0, 0, 0, 0, 0, 0])),  # unknown flag
        (0x150, bytes([9, 0, 0, 0, 0, 0, 0, 0])),  # unknown e-stop code
        (0x7FF, b"\0" * 8),  # unknown id
    ],
)
def test_decode_errors(can_id, data):
    with pytest.raises(codec.DecodeError):
        codec.decode_frame(can_id, data)


def test_encode_refuses_wire_overflow():
    with pytest.raises(ValueError):
        codec.JointTarget(0, (1e9, 0.0)).encode()
    with pytest.raises(ValueError):
        codec.ModeCtrl(speed_pct=150).encode()


def test_parse_firmware():
    burst = bytearray(88)
    burst[60:68] = b"S-V1.6-3"
    assert codec.parse_firmware(bytes(burst)) == "S-V1.6-3"
    assert codec.parse_firmware(bytes(burst[:62])) is None
