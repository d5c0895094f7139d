"""MAML.learn tells the user how far it is: a line with an ETA when verbose=1, SB3's progress_bar=True bar."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch as th

from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.maml import MAML

S, X, H = 3, 2, 4


@pytest.fixture(autouse=True)
def _one_thread():
    n = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(n)


def tiny_maml(verbose: int) -> MAML:
    rng = np.random.default_rng(0)
    T = rng.dirichlet(np.ones(S), size=(S, X))
    model = TabularModel(T, rng.uniform(-1, 1, (S, X)), np.zeros(S, dtype=bool), np.full(S, 1.0 / S))
    return MAML(
        "MlpPolicy",
        [model],
        [np.eye(S, dtype=np.float32)],
        max_steps=H,
        frames_per_batch=4 * H,
        meta_batch_size=1,
        n_envs=2,
        policy_kwargs={"net_arch": []},
        verbose=verbose,
        seed=0,
    )


LINE = re.compile(r"^MAML meta-iteration (\d+)/(\d+) +[\d.]+ s elapsed +ETA [\d.]+ s$")


@pytest.mark.parametrize(("n_iterations", "expected"), [(3, [1, 2, 3]), (20, [1, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20])])
def test_verbose_prints_a_line_with_an_eta_after_the_first_iteration_and_every_tenth(
    capsys: pytest.CaptureFixture[str], n_iterations: int, expected: list[int]
) -> None:
    tiny_maml(verbose=1).learn(n_iterations, log_interval=0)
    lines = [m for m in (LINE.match(line) for line in capsys.readouterr().out.splitlines()) if m]
    assert [int(m.group(1)) for m in lines] == expected
    assert {int(m.group(2)) for m in lines} == {n_iterations}


def test_silent_by_default(capsys: pytest.CaptureFixture[str]) -> None:
    tiny_maml(verbose=0).learn(2)
    out = capsys.readouterr()
    assert out.out == "" and "meta-iteration" not in out.err


def test_progress_bar_counts_meta_iterations(capsys: pytest.CaptureFixture[str]) -> None:
    tiny_maml(verbose=0).learn(3, progress_bar=True)
    err = capsys.readouterr().err
    assert "meta-iterations" in err and "3/3" in err
