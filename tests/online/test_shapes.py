"""online.shapes: the one shape check, on hand-worked shapes."""

import numpy as np
import pytest
import torch

from online.shapes import check_shape, shape_matches


@pytest.mark.parametrize(
    ("shape", "spec", "fits"),
    [
        ((3, 3), (3, 3), True),
        ((3, 4), (3, 3), False),
        ((3,), (3, 3), False),  # too few dims
        ((1, 3, 3), (3, 3), False),  # too many dims
        ((), (), True),
        ((5, 3), ("N", 3), True),
        ((0, 3), ("N", 3), True),  # a name matches 0 too
        ((5, 4), ("N", 3), False),
        ((7, 4, 4), ("N", 4, 4), True),
        ((7, 4, 3), ("N", 4, 4), False),
        # the same name twice must be the same size
        ((8, 8, 3), ("S", "S", 3), True),
        ((8, 9, 3), ("S", "S", 3), False),
        ((2, 8, 9), ("K", "R", "S"), True),  # different names may differ
        ((2, 8, 8), ("K", "R", "S"), True),  # ... or agree
        # a leading "..." matches any number of leading dims, none included
        ((3,), ("...", 3), True),
        ((2, 3), ("...", 3), True),
        ((4, 5, 6, 3), ("...", 3), True),
        ((4, 5, 6, 2), ("...", 3), False),
        ((), ("...", 3), False),
        ((), ("...",), True),
        ((9, 4, 4), ("...", "H", "H"), True),
        ((9, 4, 5), ("...", "H", "H"), False),
    ],
)
def test_shape_matches(shape, spec, fits):
    assert shape_matches(shape, spec) is fits


def test_shape_matches_takes_numpy_and_torch_sizes():
    assert shape_matches(np.zeros((2, 3)).shape, ("N", 3))
    assert shape_matches(torch.zeros(2, 3).shape, ("N", 3))
    assert shape_matches(np.array([2, 3], np.int64), (2, 3))  # numpy ints in a shape
    assert not shape_matches(torch.zeros(2, 4).shape, ("N", 3))


def test_check_shape_returns_its_argument():
    x = np.zeros((5, 3))
    assert check_shape(x, ("N", 3), "points") is x
    t = torch.zeros(2, 4, 4)
    assert check_shape(t, ("N", 4, 4), "poses") is t


def test_check_shape_message_names_argument_spec_and_shape():
    with pytest.raises(ValueError) as e:
        check_shape(np.zeros((5, 4)), ("N", 3), "points")
    assert str(e.value) == "points must be (N, 3), got (5, 4)"
    with pytest.raises(ValueError) as e:
        check_shape(torch.zeros(2, 3, 4), ("...", 3), "x")
    assert str(e.value) == "x must be (..., 3), got (2, 3, 4)"
    with pytest.raises(ValueError) as e:
        check_shape(np.zeros(3), (3, 3), "K")
    assert str(e.value) == "K must be (3, 3), got (3,)"  # 1-d shapes as Python writes them
    with pytest.raises(ValueError) as e:
        check_shape(np.zeros((4, 1)), ("N",), "dist")
    assert str(e.value) == "dist must be (N,), got (4, 1)"
    with pytest.raises(ValueError) as e:
        check_shape(np.zeros((8, 9, 3)), ("S", "S", 3), "img")
    assert str(e.value) == "img must be (S, S, 3), got (8, 9, 3)"


def test_check_shape_default_name_and_shapeless_input():
    with pytest.raises(ValueError, match=r"^array must be \(3,\), got \(\)$"):
        check_shape([1.0, 2.0, 3.0], (3,))  # a list has no .shape: convert first
    assert check_shape(np.float64(2.0), ()) == 2.0  # a 0-d scalar fits ()
