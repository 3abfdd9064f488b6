import math

import numpy as np
import pytest
from robot_piper.dh import dh_fk, dh_variant, matrix_from_rpy, pose_matrix, quat_from_matrix, rpy_from_matrix
from robot_piper.kinematics import KinematicsConfig, PiperKinematics


@pytest.fixture(scope="module")
def kin():
    return PiperKinematics()


def _rot_err(Ra, Rb):
    return math.acos(max(-1.0, min(1.0, (np.trace(Ra.T @ Rb) - 1) / 2)))


def test_urdf_fk_matches_current_firmware_dh(kin):
    rng = np.random.default_rng(0)
    lo, hi = kin.config.limits.lower(), kin.config.limits.upper()
    for q in [np.zeros(6), *rng.uniform(lo, hi, (20, 6))]:
        T_urdf, T_dh = kin.fk(q, "link6"), dh_fk(q, "current")
        # 0.25 mm: the URDF's rounded angles (1.5708 for pi/2) cost ~0.1 mm at full reach
        assert np.linalg.norm(T_urdf[:3, 3] - T_dh[:3, 3]) < 2.5e-4
        assert _rot_err(T_urdf[:3, :3], T_dh[:3, :3]) < 1e-3
    # the legacy (pre S-V1.6-3) DH is measurably different: the -2 degree edit matters
    assert np.linalg.norm(kin.fk(np.zeros(6), "link6")[:3, 3] - dh_fk(np.zeros(6), "legacy")[:3, 3]) > 5e-3


def test_zero_pose_matches_sdk_reference():
    T = dh_fk(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3] * 1000, [56.128, 0.0, 213.266], atol=0.01)
    np.testing.assert_allclose(np.degrees(rpy_from_matrix(T[:3, :3])), [0.0, 85.0, 0.0], atol=1e-6)


def test_fk_of_ik_within_1mm_and_half_degree(kin):
    rng = np.random.default_rng(3)
    lo, hi = kin.config.limits.lower(), kin.config.limits.upper()
    home = np.array([0.0, 1.0, -1.0, 0.0, 0.3, 0.0])
    for i in range(25):
        q_true = rng.uniform(0.8 * lo, 0.8 * hi)
        T = kin.fk(q_true)
        seed = home if i % 2 else q_true + rng.normal(0, 0.2, 6)
        r = kin.ik(T, seed)
        assert r.reachable, r.message
        assert np.all(r.q_rad >= lo) and np.all(r.q_rad <= hi)
        T_back = kin.fk(r.q_rad)
        assert np.linalg.norm(T_back[:3, 3] - T[:3, 3]) < 1e-3
        assert math.degrees(_rot_err(T_back[:3, :3], T[:3, :3])) < 0.5


def test_unreachable_pose_is_reported(kin):
    T = pose_matrix((1.5, 0.0, 0.3), (0.0, 0.0, 0.0))
    r = kin.ik(T, np.zeros(6))
    assert not r.reachable
    assert "unreachable" in r.message and r.position_error_m > 0.5
    assert np.all(r.q_rad >= kin.config.limits.lower()) and np.all(r.q_rad <= kin.config.limits.upper())
    bad = kin.ik(np.full((4, 4), np.nan), np.zeros(6))
    assert not bad.reachable and "finite" in bad.message


def test_seed_outside_limits_is_clamped(kin):
    q_true = np.array([0.3, 1.2, -1.1, 0.2, 0.4, -0.3])
    seed = np.array([5.0, -0.5, 0.2, np.nan, 9.0, -9.0])  # J2/J3 beyond their 0 bounds, J4 NaN
    clamped = kin.clamp_seed(seed)
    assert np.all(clamped > kin.config.limits.lower()) and np.all(clamped < kin.config.limits.upper())
    assert kin.ik(kin.fk(q_true), seed).reachable


def test_tcp_offset_is_configurable():
    flange = PiperKinematics(KinematicsConfig(tcp_offset_m=(0.0, 0.0, 0.0)))
    q = np.array([0.2, 0.8, -0.9, 0.1, 0.5, 0.3])
    T_flange = flange.fk(q)
    T_tcp = PiperKinematics().fk(q)
    np.testing.assert_allclose(T_tcp[:3, 3], T_flange[:3, 3] + 0.145 * T_flange[:3, 2], atol=1e-9)


def test_link_transforms_compose_to_fk(kin):
    q = np.array([0.4, 1.0, -0.8, 0.3, -0.2, 0.5])
    links = {child: (parent, T) for parent, child, T in kin.link_transforms(q)}
    T, frame = np.eye(4), "tcp"
    while frame in links:
        parent, T_pc = links[frame]
        T, frame = T_pc @ T, parent
    assert frame == "base_link"
    np.testing.assert_allclose(T, kin.fk(q), atol=1e-9)


def test_rotation_helpers_round_trip():
    rpy = np.array([0.3, -0.7, 2.1])
    R = matrix_from_rpy(rpy)
    np.testing.assert_allclose(rpy_from_matrix(R), rpy, atol=1e-12)
    x, y, z, w = quat_from_matrix(R)
    assert math.isclose(x * x + y * y + z * z + w * w, 1.0)
    assert dh_variant("S-V1.6-2") == "legacy" and dh_variant("S-V1.8-8") == "current" and dh_variant(None) == "current"


def test_legacy_urdf_matches_legacy_dh():
    legacy = PiperKinematics(KinematicsConfig(variant="legacy"))
    rng = np.random.default_rng(5)
    for q in rng.uniform(legacy.config.limits.lower(), legacy.config.limits.upper(), (10, 6)):
        assert np.linalg.norm(legacy.fk(q, "link6")[:3, 3] - dh_fk(q, "legacy")[:3, 3]) < 2.5e-4
