"""Orthogonal arrays: the standard tables, strength 2, names, the paper's example."""

import itertools

import numpy as np
import pytest

from models.paper import w_fixed
from taguchi import SYMBOL_SIGN, orthogonal_array, smallest_array_for, three_level_array
from taguchi.arrays import MAX_BASIC_FACTORS, basic_factors

# Taguchi's L9 as printed in textbooks (1-based symbols).
L9_TEXTBOOK = [
    [1, 1, 1, 1], [1, 2, 2, 2], [1, 3, 3, 3],
    [2, 1, 2, 3], [2, 2, 3, 1], [2, 3, 1, 2],
    [3, 1, 3, 2], [3, 2, 1, 3], [3, 3, 2, 1],
]


def assert_strength_two(array: np.ndarray) -> None:
    """Every pair of columns holds each of the 9 level pairs equally often."""
    runs, columns = array.shape
    assert set(np.unique(array)) <= {0, 1, 2}
    i, j = np.triu_indices(columns, k=1)
    codes = 3 * array[:, i].astype(int) + array[:, j]          # (runs, pairs), 0..8
    counts = (codes[..., None] == np.arange(9)).sum(axis=0)     # (pairs, 9)
    assert np.all(counts == runs // 9), "some column pair is unbalanced"
    # and each column on its own is balanced
    singles = (array[..., None] == np.arange(3)).sum(axis=0)
    assert np.all(singles == runs // 3)


def test_l9_is_the_textbook_table():
    assert orthogonal_array("L9").tolist() == (np.array(L9_TEXTBOOK) - 1).tolist()


def test_l27_columns_follow_design_section_3():
    expected = []
    for a, b, c in itertools.product(range(3), repeat=3):  # a slowest
        expected.append([x % 3 for x in (a, b, a + b, 2 * a + b, c, a + c, 2 * a + c, b + c,
                                         a + b + c, 2 * a + b + c, 2 * b + c, a + 2 * b + c,
                                         2 * a + 2 * b + c)])
    array = orthogonal_array("L27")
    assert array.shape == (27, 13)
    assert np.issubdtype(array.dtype, np.integer)
    assert array.tolist() == expected


@pytest.mark.parametrize("name", ["L3", "L9", "L27", "L81", "L243"])
def test_named_arrays_have_strength_two(name):
    array = orthogonal_array(name)
    k = basic_factors(name)
    assert array.shape == (3**k, (3**k - 1) // 2)
    assert_strength_two(array)


@pytest.mark.parametrize("k", range(2, 7))
def test_every_prefix_of_columns_is_returned_with_strength_two(k):
    full = three_level_array(k)
    for columns in (1, 2, full.shape[1] // 2, full.shape[1]):
        part = three_level_array(k, columns)
        assert part.shape == (3**k, columns)
        assert np.array_equal(part, full[:, :columns])
        assert_strength_two(part)


def test_arrays_are_read_only():
    with pytest.raises(ValueError):
        orthogonal_array("L27")[0, 0] = 1


def test_paper_example_experiment_7_variable_4_is_level_d_307():
    # 1-based experiment 7, variable 4 -> 0-based [6, 3]; 1-based symbol 3 = D.
    array = orthogonal_array("L27")
    assert array[6, 3] + 1 == 3
    level = w_fixed()[3] * (1.0 + 0.5 * SYMBOL_SIGN[array[6, 3]])
    assert level == pytest.approx(307.0)
    # and the coding puts I (x 1.5) on symbol 1, O (x 1) on symbol 2.
    assert SYMBOL_SIGN.tolist() == [1.0, 0.0, -1.0]


@pytest.mark.parametrize("name", ["L8", "L10", "l27", "L1", "L", "", "L27 ", 27, None,
                                  f"L{3 ** (MAX_BASIC_FACTORS + 1)}"])
def test_unknown_array_name_raises_naming_array(name):
    with pytest.raises(ValueError, match="array"):
        orthogonal_array(name)


@pytest.mark.parametrize(("k", "columns"), [(0, None), (MAX_BASIC_FACTORS + 1, None),
                                            (2.0, None), (True, None), (2, 0), (2, 5),
                                            (3, 14)])
def test_bad_sizes_raise(k, columns):
    with pytest.raises(ValueError):
        three_level_array(k, columns)


@pytest.mark.parametrize(("factors", "name"), [(1, "L3"), (2, "L9"), (4, "L9"), (5, "L27"),
                                                (12, "L27"), (13, "L27"), (14, "L81")])
def test_smallest_array_for(factors, name):
    assert smallest_array_for(factors) == name


def test_smallest_array_for_refuses_nonsense():
    with pytest.raises(ValueError):
        smallest_array_for(0)
