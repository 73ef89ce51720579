"""Gripper models: conventions' finger layouts, inverse maps, Jacobians, symmetry, parsing."""
import math

import numpy as np
import pytest

from planner.grippers import (
    EquilateralGripper,
    Gripper,
    GripperError,
    ParallelJawGripper,
    TwoFingerGripper,
    gripper_from_dict,
    rotation,
)

GRIPPERS = [EquilateralGripper(0.12), ParallelJawGripper(0.03, 0.15), TwoFingerGripper(0.15)]


def _random_configs(rng, m=7):
    pose = rng.uniform(-0.05, 0.05, (m, 3))
    pose[:, 2] = rng.uniform(-4, 4, m)
    return pose, rng.uniform(0.02, 0.09, m)


def test_conventions_layouts_exactly():
    p, th, sg = np.array([0.01, -0.02]), 0.7, 0.05
    R = rotation(th)
    F = EquilateralGripper(0.12).fingers(np.r_[p, th], sg)
    for k in range(3):
        a = th + 2 * np.pi * k / 3
        assert np.allclose(F[k], p + sg * np.array([np.cos(a), np.sin(a)]), atol=1e-15)
    F = ParallelJawGripper(0.03, 0.15).fingers(np.r_[p, th], sg)
    assert np.allclose(F[0], p + R @ [-0.015, 0]) and np.allclose(F[1], p + R @ [0.015, 0])
    assert np.allclose(F[2], p + R @ [0, sg])
    F = TwoFingerGripper(0.15).fingers(np.r_[p, th], sg)
    assert np.allclose(F[0], p - R @ [sg / 2, 0]) and np.allclose(F[1], p + R @ [sg / 2, 0])


@pytest.mark.parametrize("g", GRIPPERS, ids=lambda g: g.type_name)
def test_pose_from_pair_inverts_fingers(g):
    rng = np.random.default_rng(0)
    pose, sig = _random_configs(rng)
    F = g.fingers(pose, sig)
    for i, j in g.contact_pairs:
        p2, s2, valid = g.pose_from_pair(i, j, F[:, i], F[:, j])
        assert valid.all()
        assert np.abs(g.fingers(p2, s2) - F).max() < 1e-12
        k = g.third_index(i, j)
        if k is not None:
            fk, ok = g.third_finger(i, j, F[:, i], F[:, j])
            assert ok.all() and np.abs(fk - F[:, k]).max() < 1e-12


@pytest.mark.parametrize("g", GRIPPERS, ids=lambda g: g.type_name)
def test_pair_distance_strictly_increasing(g):
    s = np.linspace(1e-3, g.sigma_max, 200)
    for i, j in g.contact_pairs:
        assert np.all(np.diff(g.pair_distance(i, j, s)) > 0)


@pytest.mark.parametrize("g", GRIPPERS, ids=lambda g: g.type_name)
def test_jacobian_and_pair_sigma_derivatives(g):
    rng = np.random.default_rng(1)
    pose, sig = _random_configs(rng)
    J = g.finger_jacobian(pose, sig)
    h = 1e-6
    for a in range(4):
        dq = np.zeros(4)
        dq[a] = h
        num = (g.fingers(pose + dq[:3], sig + dq[3]) - g.fingers(pose - dq[:3], sig - dq[3])) / (2 * h)
        assert np.abs(num - J[..., a]).max() < 1e-8
    for i, j in g.contact_pairs:
        d = g.pair_distance(i, j, sig)
        s0, ds, d2s, valid = g.pair_sigma(i, j, d)
        assert valid.all() and np.allclose(s0, sig, atol=1e-12)
        s_p = g.pair_sigma(i, j, d + 1e-6)[0]
        s_m = g.pair_sigma(i, j, d - 1e-6)[0]
        assert np.allclose(ds, (s_p - s_m) / 2e-6, rtol=1e-5)
        assert np.allclose(d2s, (s_p - 2 * s0 + s_m) / 1e-12, atol=2e-3 * np.abs(ds).max())


def test_parallel_jaw_nonexistent_configurations():
    g = ParallelJawGripper(0.03, 0.15)
    # fingers 2 and 3 closer than c/2 cannot be placed
    _, _, _, valid = g.pair_sigma(1, 2, np.array([0.01, 0.016]))
    assert valid.tolist() == [False, True]
    with pytest.raises(ValueError):
        g.pair_sigma(0, 1, np.array([0.03]))


@pytest.mark.parametrize("g", [EquilateralGripper(0.12), TwoFingerGripper(0.15)], ids=lambda g: g.type_name)
def test_symmetry_relabelling_is_the_same_physical_configuration(g):
    rng = np.random.default_rng(2)
    for _ in range(10):
        pose = np.r_[rng.uniform(-0.02, 0.02, 2), rng.uniform(0, 2 * np.pi)]
        contacts = {0: 1.25, 1: 7.5}
        cpose, ccontacts = g.canonical_pose(pose, contacts)
        assert 0 <= cpose[2] < g.symmetry_period
        Fa = g.fingers(pose, 0.05)
        Fb = g.fingers(cpose, 0.05)
        for k, s in contacts.items():
            assert np.allclose(Fa[k], Fb[[f for f, v in ccontacts.items() if v == s][0]], atol=1e-12)
        # the finger SET is invariant under the symmetry shift
        Fc = g.fingers(pose + np.r_[0, 0, g.symmetry_period], 0.05)
        assert np.allclose(np.sort(Fa, axis=0), np.sort(Fc, axis=0), atol=1e-12)
    assert g.copies == round(2 * math.pi / g.symmetry_period)


def test_new_gripper_is_one_class():
    class Isosceles(Gripper):
        """Apex finger 3 on the axis, fingers 1, 2 at the base; a triangle scaled by sigma."""
        type_name = "isosceles-test"

        def local_fingers(self, sigma):
            sigma = np.asarray(sigma, float)
            V = np.array([[-0.6, -0.4], [0.6, -0.4], [0.0, 1.0]])
            return sigma[..., None, None] * V

        @property
        def contact_pairs(self):
            return ((0, 1), (1, 2), (2, 0))

    g = Isosceles(0.1)
    rng = np.random.default_rng(4)
    pose, sig = _random_configs(rng)
    F = g.fingers(pose, sig)
    for i, j in g.contact_pairs:
        p2, s2, valid = g.pose_from_pair(i, j, F[:, i], F[:, j])
        assert valid.all() and np.abs(g.fingers(p2, s2) - F).max() < 1e-9
    J = g.finger_jacobian(pose, sig)
    assert np.allclose(J[..., 3] * sig[:, None, None], g.fingers(pose, sig) - pose[:, None, :2], atol=1e-9)


@pytest.mark.parametrize("data,msg", [
    ({"sigma_max": 0.1}, "no 'type'"),
    ({"type": "four-finger", "sigma_max": 0.1}, "unknown gripper type"),
    ({"type": "parallel-jaw", "sigma_max": 0.1}, "needs field"),
    ({"type": "equilateral", "sigma_max": -1}, "positive"),
    ({"type": "equilateral", "sigma_max": "big"}, "must be a number"),
    ({"type": "equilateral", "sigma_max": 0.1, "colour": "red"}, "unknown field"),
    ([1, 2], "JSON object"),
])
def test_gripper_from_dict_errors(data, msg):
    with pytest.raises(GripperError, match=msg):
        gripper_from_dict(data)


def test_gripper_round_trip():
    for g in GRIPPERS:
        g2 = gripper_from_dict(g.to_dict())
        assert type(g2) is type(g) and g2.to_dict() == g.to_dict()


# ----------------------------------------------------------------------------- explicit rotations = einsum, bit for bit
def _einsum_rotation(theta):
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


@pytest.mark.parametrize("gripper", [EquilateralGripper(0.12), ParallelJawGripper(0.05, 0.15), TwoFingerGripper(0.1)],
                         ids=lambda g: g.type_name)
@pytest.mark.parametrize("shape", [(), (1,), (57,), (4, 9)])
def test_fingers_and_jacobian_are_the_einsum_formulas_bit_for_bit(gripper, shape):
    """grippers.fingers, finger_jacobian, pose_from_pair and rotation replaced np.stack / np.einsum by explicit
    arithmetic: the same floats (signed zeros included) as the einsum formulas they replaced."""
    from planner.grippers import rotation
    rng = np.random.default_rng(len(shape) + gripper.n_fingers)
    theta = rng.uniform(-7, 7, shape)
    theta.flat[:4] = [0.0, -0.0, np.pi, -np.pi / 2][:theta.size]
    sigma = rng.uniform(0.0, 0.1, shape)
    sigma.flat[:2] = [0.0, 0.05][:sigma.size]
    pose = np.concatenate([rng.uniform(-0.1, 0.1, shape + (2,)), theta[..., None]], axis=-1)
    bits = lambda x: np.ascontiguousarray(x).view(np.int64)  # noqa: E731
    R = _einsum_rotation(theta)
    assert np.array_equal(bits(rotation(theta)), bits(R))
    L, Ls = gripper.local_fingers(sigma), gripper.local_fingers_dsigma(sigma)
    rel = np.einsum("...ab,...kb->...ka", R, L)
    assert np.array_equal(bits(gripper.fingers(pose, sigma)), bits(pose[..., None, :2] + rel))
    J = np.zeros(rel.shape + (4,))
    J[..., 0, 0] = 1.0
    J[..., 1, 1] = 1.0
    J[..., :, 2] = np.stack([-rel[..., 1], rel[..., 0]], axis=-1)
    J[..., :, 3] = np.einsum("...ab,...kb->...ka", R, Ls)
    assert np.array_equal(bits(gripper.finger_jacobian(pose, sigma)), bits(J))
    f = gripper.fingers(pose, sigma)
    for i, j in gripper.contact_pairs:
        fi, fj = f[..., i, :], f[..., j, :]
        got = gripper.pose_from_pair(i, j, fi, fj)
        v = fj - fi
        sig, _, _, valid = gripper.pair_sigma(i, j, np.linalg.norm(v, axis=-1))
        Lp = gripper.local_fingers(np.where(valid, sig, max(gripper.sigma_max, 1e-3) * 0.5))
        lv = Lp[..., j, :] - Lp[..., i, :]
        th = np.mod(np.arctan2(v[..., 1], v[..., 0]) - np.arctan2(lv[..., 1], lv[..., 0]), 2 * np.pi)
        p = fi - np.einsum("...ab,...b->...a", _einsum_rotation(th), Lp[..., i, :])
        assert np.array_equal(bits(got[0]), bits(np.concatenate([p, th[..., None]], axis=-1)))


def _pose_from_pair_reference(g, i, j, fi, fj):
    """Gripper.pose_from_pair as first written (full local_fingers, norm, _rotate): the floats to keep."""
    from planner.grippers import _rotate
    fi = np.asarray(fi, dtype=float)
    fj = np.asarray(fj, dtype=float)
    v = fj - fi
    d = np.linalg.norm(v, axis=-1)
    sigma, _, _, valid = g.pair_sigma(i, j, d)
    sig_eval = np.where(valid, sigma, max(g.sigma_max, 1e-3) * 0.5)
    L = g.local_fingers(sig_eval)
    lv = L[..., j, :] - L[..., i, :]
    theta = np.mod(np.arctan2(v[..., 1], v[..., 0]) - np.arctan2(lv[..., 1], lv[..., 0]), 2 * np.pi)
    p = fi - _rotate(theta, L[..., i, None, :])[..., 0, :]
    return np.concatenate([p, theta[..., None]], axis=-1), sigma, valid


@pytest.mark.parametrize("gripper", [EquilateralGripper(0.12), TwoFingerGripper(0.12), ParallelJawGripper(0.03, 0.12)])
@pytest.mark.parametrize("shape", [(), (7,), (2, 5)])
def test_pose_from_pair_keeps_its_floats(gripper, shape):
    rng = np.random.default_rng(len(shape))
    fi = rng.normal(scale=0.03, size=shape + (2,))
    fj = rng.normal(scale=0.03, size=shape + (2,))
    if shape:
        fj.reshape(-1, 2)[0] = fi.reshape(-1, 2)[0]         # a degenerate pair (no opening gives distance 0)
    for i, j in gripper.contact_pairs:
        got = gripper.pose_from_pair(i, j, fi, fj)
        want = _pose_from_pair_reference(gripper, i, j, fi, fj)
        for a, b in zip(got, want):
            assert np.shape(a) == np.shape(b)
            np.testing.assert_array_equal(a, b)
        # and it is the configuration it claims: finger i at fi, finger j at fj where valid
        pose, sigma, valid = got
        F = gripper.fingers(pose, np.where(valid, sigma, 0.06))
        ok = np.asarray(valid)
        np.testing.assert_allclose(F[..., i, :][ok], fi[ok], atol=1e-12)
        np.testing.assert_allclose(F[..., j, :][ok], fj[ok], atol=1e-12)
