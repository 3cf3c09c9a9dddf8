"""The accuracy probes' pieces (benchmarks/probes.py), against values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks import probes as P


def test_side_scores_by_hand():
    # bins (1, 2, 1): a descriptor [a, b] has the odd part (a - b) / 2.
    train = np.array([[1.0, 0.0], [2.0, 0.0]])  # odd parts 0.5 and 1.0, mean 0.75
    s = P.side_scores(train, np.array([0, 1]), (1, 2, 1), np.array([[1.0, 0.0]]),
                      np.array([[0.0, 1.0]]))
    # Nearest: the true side sits on a row (0), the turned one 2 from [1, 0].
    assert s["nearest"] == pytest.approx([2.0])
    assert s["odd mean"] == pytest.approx([0.5 * 0.75])
    # No augmentation rows: the rows' own spread, (0.25^2 + 0.25^2) / 2 = 0.0625 (1x1: the
    # shrinkage leaves it); 0.5 * 0.75 / 0.0625 = 6.
    assert s["odd LDA"] == pytest.approx([6.0])
    assert s["own odd part (EM)"] == pytest.approx([1.0])


def test_side_scores_nearest_body_by_hand():
    # bins (1, 2, 1). Body 0's row [1, 0] is nearest the turned view; body 1's row [0, 3]
    # is nearer the true view [0, 2] than to the turned one [2, 0].
    train = np.array([[1.0, 0.0], [0.0, 3.0]])
    V = np.array([[0.0, 2.0], [0.0, 2.0]])
    turned = V[:, ::-1]
    s = P.side_scores(train, np.array([0, 1]), (1, 2, 1), V, turned, bodies=np.array([0, 1]))
    # Every row: turned 1 from [1, 0], true 1 from [0, 3]: no preference.
    np.testing.assert_allclose(s["nearest"], [0.0, 0.0])
    # Body 0 (best of the sides: 1) against body 1 (1): a tie goes to body 0, whose rows put
    # the true view 5 away and the turned one 1 away: -4.
    np.testing.assert_allclose(s["nearest body"], [-4.0, -4.0])
    # Body 1's row at [0, 2.2] (true view 0.04 away, turned 8.84) is nearer than body 0's
    # best (1): it is chosen and prefers the true side.
    s = P.side_scores(np.array([[1.0, 0.0], [0.0, 2.2]]), np.array([0, 1]), (1, 2, 1), V,
                      turned, bodies=np.array([0, 1]))
    np.testing.assert_allclose(s["nearest body"], [8.84 - 0.04] * 2, rtol=1e-12)
    assert "nearest body" not in P.side_scores(train, np.array([0, 1]), (1, 2, 1), V, turned)


def test_side_scores_whiten_by_the_within_pose_spread():
    # Frame 0 and its copy on another body differ only in the second odd value, so that one
    # is nuisance: the LDA leans on the first, where the mean odd part is small.
    train = np.array([[1.0, 0.0, 0.0, 0.0], [1.0, 3.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0]])
    copies = np.array([0, 0, 2])
    bins = (1, 4, 1)  # odd parts (V0 - V2) / 2 and (V1 - V3) / 2
    V = np.array([[0.2, -3.0, 0.0, 0.0]])  # first odd value positive, second strongly negative
    turned = np.roll(V.reshape(1, 1, 4, 1), 2, axis=2).reshape(1, -1)
    s = P.side_scores(train, copies, bins, V, turned, shrink=0.01)
    assert s["odd mean"][0] < 0 < s["odd LDA"][0]


def test_floor_offset_by_hand():
    feet = [[0.10, 0.0, 0.0], [0.14, 0.02, 0.02]]
    shins = [[0.0, 0.0, 0.08], [0.02, 0.02, 0.12]]
    np.testing.assert_allclose(P.floor_offset(np.array(feet + shins)), [0.11, 0.0], atol=1e-15)
    np.testing.assert_array_equal(P.floor_offset(np.zeros((0, 3))), [0.0, 0.0])
    np.testing.assert_array_equal(P.floor_offset(np.array(feet)), [0.0, 0.0])


def test_soft_neighbours_by_hand():
    idx, w = P.soft_neighbours(np.array([[4.0, 1.0, 9.0]]), k=2, temperature=0.1)
    np.testing.assert_array_equal(idx, [[1, 0]])
    e = math.exp(-(4.0 - 1.0) / 0.1)
    np.testing.assert_allclose(w, [[1 / (1 + e), e / (1 + e)]], rtol=1e-12)


def test_group_bin_weights_follow_the_group():
    rng = np.random.default_rng(0)
    f = rng.normal(size=(200, 2))
    V = np.c_[f[:, 0], rng.normal(size=200), np.ones(200)]  # bin 0 is feature 0; bin 2 is fixed
    w = P.group_bin_weights(V, f, [0])
    assert w.mean() == pytest.approx(1.0)
    assert w[2] == 0.0
    assert w[0] == pytest.approx(3.0 * 1.0 / (1.0 + np.corrcoef(V[:, 1], f[:, 0])[0, 1] ** 2),
                                 rel=1e-9)
    assert w[0] > 10 * w[1]


def test_mean_rms_wraps_the_angles():
    est = np.deg2rad([[179.0, 10.0], [0.0, 0.0]])
    tru = np.deg2rad([[-179.0, 10.0], [3.0, 4.0]])
    # Frame 0: 2 deg on one channel of two -> sqrt(2); frame 1: sqrt((9 + 16) / 2).
    assert P.mean_rms_deg(est, tru) == pytest.approx((math.sqrt(2) + math.sqrt(12.5)) / 2)


@settings(max_examples=40, deadline=None)
@given(st.floats(-85.0, 85.0), st.floats(-175.0, 175.0))
def test_tilt_round_trip(pitch, roll):
    pr = np.deg2rad([[pitch, roll]])
    R = P._tilt_matrices(pr)
    np.testing.assert_allclose(P.tilt_pitch_roll(R), pr, atol=1e-9)
    # The angle between two tilts that differ by a roll of d degrees is d.
    other = P._tilt_matrices(np.deg2rad([[pitch, roll + 5.0]]))
    assert P.tilt_error_deg(R, other)[0] == pytest.approx(5.0, abs=1e-6)


def test_the_cli_refuses_held_out_protocols(tmp_path, capsys):
    assert P.main(["--out", str(tmp_path / "o"), "--protocols", "salsa-leads"]) == 2
    err = capsys.readouterr().err
    assert "--protocols: salsa-leads is not a dev protocol" in err and "chicken" in err
    assert not (tmp_path / "o").exists()
