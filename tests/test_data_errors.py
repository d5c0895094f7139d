"""Named errors at the edges of the data: files that are no CSV dataset, a path where data belong, a Minari id taken."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cfb_sb3 import NaiveModel, ObservationalDataset, manski_bounds, statistics_from_data, weak_confounding_bounds
from cfb_sb3.data.demonstrations import sample_demonstrations
from cfb_sb3.core.cmdp import TabularCMDP


def small_dataset(n_episodes: int = 20, seed: int = 0) -> ObservationalDataset:
    """Two states, two actions, a coin-flip confounder; state 1 terminal."""
    next_state = np.array([[[0, 1], [1, 0]], [[1, 1], [1, 1]]])
    reward = np.array([[[0.0, 1.0], [1.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])
    behaviour = np.array([[[0.9, 0.1], [0.1, 0.9]], [[0.5, 0.5], [0.5, 0.5]]])
    cmdp = TabularCMDP(
        np.full((2, 2), 0.5), next_state, reward, np.array([False, True]), np.array([1.0, 0.0]), behaviour, horizon=5
    )
    return sample_demonstrations(cmdp, n_episodes, seed=seed)


# ----------------------------------------------------------------------------- binary files
BINARY = {
    "hdf5": (b"\x89HDF\r\n\x1a\n" + bytes(range(256)), "an HDF5 file"),
    "zip": (b"PK\x03\x04" + bytes(100), "a zip archive"),
    "npy": (b"\x93NUMPY\x01\x00" + bytes(50), "a NumPy .npy array"),
    "nul": (b"task,episode\n" + bytes(range(256)) * 4, "binary (it holds NUL bytes)"),
    "latin-1": ("task,episode,t,state\n# caf\xe9\n".encode("latin-1"), "not UTF-8"),
}


@pytest.mark.parametrize("kind", BINARY)
def test_a_binary_file_is_named_not_a_csv_dataset(tmp_path: Path, kind: str) -> None:
    content, what = BINARY[kind]
    path = tmp_path / f"demos.{kind}"
    path.write_bytes(content)
    with pytest.raises(ValueError) as info:
        ObservationalDataset.load(path)
    message = str(info.value)
    assert message.startswith(f"{path}: not a CSV dataset")
    assert what in message
    assert not isinstance(info.value, UnicodeDecodeError)


def test_non_utf8_bytes_after_the_first_64_kib_are_named_too(tmp_path: Path) -> None:
    good = small_dataset(700)
    path = good.save(tmp_path / "demos.csv")
    text = path.read_bytes()
    assert len(text) > 70_000
    path.write_bytes(text[:-200] + b"\xff\xfe" + text[-198:])
    with pytest.raises(ValueError, match=r"demos\.csv: not a CSV dataset: byte \d+ of a line is not UTF-8"):
        ObservationalDataset.load(path)


def test_a_utf8_csv_still_loads(tmp_path: Path) -> None:
    data = small_dataset()
    assert ObservationalDataset.load(data.save(tmp_path / "demos.csv")) == data


# ----------------------------------------------------------------------------- a path is not data
@pytest.mark.parametrize("as_path", [str, Path])
@pytest.mark.parametrize(
    ("name", "call"),
    [
        ("manski_bounds", lambda d: manski_bounds(d)),
        ("weak_confounding_bounds", lambda d: weak_confounding_bounds(d, alpha=0.1, beta=0.1)),
        ("statistics_from_data", lambda d: statistics_from_data(d, 2, 2, (0.0, 1.0))),
        ("NaiveModel.from_dataset", lambda d: NaiveModel.from_dataset(d)),
    ],
)
def test_a_path_where_data_belong_says_pass_a_dataset(tmp_path: Path, as_path, name: str, call) -> None:
    path = small_dataset().save(tmp_path / "file.csv")
    with pytest.raises(ValueError) as info:
        call(as_path(path))
    message = str(info.value)
    assert message.startswith(f"{name} got the ")
    assert str(path) in message
    assert "pass a dataset (ObservationalDataset.load(path)" in message
    assert "n_states is required" not in message
    assert call(ObservationalDataset.load(path)) is not None  # and the remedy it names works


# ----------------------------------------------------------------------------- a Minari id taken
@pytest.fixture
def minari_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    pytest.importorskip("minari")
    pytest.importorskip("h5py", reason="minari's default (HDF5) storage needs h5py: install minari[hdf5]")
    home = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(home))
    return home


def test_a_second_to_minari_names_the_id_and_how_to_overwrite(minari_home: Path) -> None:
    first, second = small_dataset(seed=0), small_dataset(30, seed=1)
    first.to_minari("cfb/test-v0", author="tests")
    with pytest.raises(ValueError) as info:
        second.to_minari("cfb/test-v0", author="tests")
    message = str(info.value)
    assert "a Minari dataset 'cfb/test-v0' already exists at" in message and str(minari_home) in message
    assert "overwrite=True" in message
    assert ObservationalDataset.from_minari("cfb/test-v0") == first  # untouched
    second.to_minari("cfb/test-v0", overwrite=True, author="tests")
    assert ObservationalDataset.from_minari("cfb/test-v0") == second
    assert [p.name for p in (minari_home / "cfb").iterdir() if "test-v0" in p.name] == ["test-v0"]  # no backup left


def test_a_failed_overwrite_keeps_the_old_dataset(minari_home: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import minari

    first = small_dataset(seed=0)
    first.to_minari("cfb/test-v0", author="tests")

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    with monkeypatch.context() as patch:
        patch.setattr(minari, "create_dataset_from_buffers", broken)
        with pytest.raises(RuntimeError, match="disk full"):
            small_dataset(30, seed=1).to_minari("cfb/test-v0", overwrite=True)
    assert ObservationalDataset.from_minari("cfb/test-v0") == first
    assert [p.name for p in (minari_home / "cfb").iterdir() if "test-v0" in p.name] == ["test-v0"]
