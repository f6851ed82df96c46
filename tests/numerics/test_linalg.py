"""numerics.linalg.expm against closed forms (rotation, diagonal, nilpotent) and identities."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from numerics.linalg import expm


@pytest.mark.parametrize("angle", [0.1, 1.0, math.pi, 40.0])
def test_expm_of_a_rotation_generator_is_cos_sin_also_at_large_norm(angle):
    a = np.array([[0.0, -angle], [angle, 0.0]])
    ref = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    assert np.allclose(expm(a), ref, rtol=0, atol=1e-11)


def test_expm_of_a_diagonal_matrix_is_the_exponential_of_its_entries():
    d = np.array([-30.0, -1.0, 0.0, 2.5])
    assert np.allclose(expm(np.diag(d)), np.diag(np.exp(d)), rtol=1e-12, atol=0)


def test_expm_of_a_nilpotent_matrix_ends_the_series():
    n = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    ref = np.eye(3) + n + n @ n / 2.0
    assert np.allclose(expm(n * 1.0), ref, rtol=0, atol=1e-14)


def test_expm_of_zero_and_empty_matrices():
    assert np.array_equal(expm(np.zeros((3, 3))), np.eye(3))
    assert expm(np.zeros((0, 0))).shape == (0, 0)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9))
def test_expm_times_expm_of_the_negative_is_the_identity(values):
    a = np.array(values).reshape(3, 3)
    assert np.allclose(expm(a) @ expm(-a), np.eye(3), rtol=0, atol=1e-10)
