"""Label encoding (paper parameterisation) and label files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from roadside_perception.errors import DatasetError
from roadside_perception.geometry import GridBounds, angle_diff
from roadside_perception.ground_truth.labels import (
    decode_labels,
    encode_labels,
    format_labels,
    in_grid,
    read_label_file,
    write_label_file,
)

GRID = GridBounds(-32.0, 32.0, -20.0, 44.0)


def test_encoding_matches_design_conventions() -> None:
    lab = encode_labels(np.array([-32.0, 32.0, 0.0]), np.array([44.0, -20.0, 12.0]),
                        np.array([1.8, 2.5, 2.0]), np.array([4.5, 12.0, 20.0]),
                        np.array([0.0, np.pi / 2, -np.pi]), GRID)
    assert np.allclose(lab[:, 0], [0.0, 1.0, 0.5])  # x_hat east
    assert np.allclose(lab[:, 1], [0.0, 1.0, 0.5])  # y_hat = (y_max - y) / height: north is 0
    assert np.allclose(lab[:, 2:4], [[0.09, 0.225], [0.125, 0.6], [0.1, 1.0]])
    assert np.allclose(lab[:, 4], [0.5, 0.75, 1.0])  # -pi wraps to +pi -> psi_hat = 1
    assert list(in_grid(lab)) == [True, True, True]
    assert list(in_grid(np.array([[1.01, 0.5, 0, 0, 0], [0.5, -0.1, 0, 0, 0]]))) == [False, False]
    assert encode_labels(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0),
                         GRID).shape == (0, 5)


@settings(max_examples=50, deadline=None)
@given(st.floats(-32, 32), st.floats(-20, 44), st.floats(0.5, 3), st.floats(2, 18),
       st.floats(-10, 10))
def test_decode_inverts_encode(x: float, y: float, w: float, ln: float, yaw: float) -> None:
    lab = encode_labels(np.array([x]), np.array([y]), np.array([w]), np.array([ln]),
                        np.array([yaw]), GRID, size_norm_m=25.0)
    assert np.all((lab[:, 4] > 0) & (lab[:, 4] <= 1))
    back = decode_labels(lab, GRID, size_norm_m=25.0)[0]
    assert np.allclose(back[:4], [x, y, w, ln], atol=1e-9)
    assert abs(angle_diff(back[4], yaw)) < 1e-9


def test_label_file_round_trip(tmp_path: Path) -> None:
    ids = np.array([3, 12])
    lab = np.array([[0.1, 0.2, 0.09, 0.225, 0.5], [0.9, 0.8, 0.125, 0.6, 1.0]])
    write_label_file(tmp_path / "a.txt", ids, lab)
    text = (tmp_path / "a.txt").read_text()
    assert text.splitlines()[0] == "3 0.100000 0.200000 0.090000 0.225000 0.500000"
    got_ids, got = read_label_file(tmp_path / "a.txt")
    assert list(got_ids) == [3, 12] and np.allclose(got, lab)
    assert format_labels(np.zeros(0), np.zeros((0, 5))) == ""
    write_label_file(tmp_path / "e.txt", np.zeros(0), np.zeros((0, 5)))
    assert read_label_file(tmp_path / "e.txt")[1].shape == (0, 5)


def test_bad_label_file(tmp_path: Path) -> None:
    (tmp_path / "b.txt").write_text("3 0.1 0.2 0.3 0.4 0.5\n3 0.1 0.2\n")
    with pytest.raises(DatasetError, match=r"b.txt:2: '3 0.1 0.2'; expected 'vehicle_id"):
        read_label_file(tmp_path / "b.txt")
    with pytest.raises(DatasetError, match=r"cannot read label file"):
        read_label_file(tmp_path / "missing.txt")
