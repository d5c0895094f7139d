"""The committed main-job results are what this code makes: the first iterations of every committed run of
``results/pick-up-key`` (the README's main job), recomputed from its committed meta-initialisations.

Each run's first :data:`ITERATIONS` rows must equal the committed CSV's byte for byte.  A change that alters what
adaptation computes fails here until ``results/pick-up-key`` is regenerated on purpose (``cfb experiment
pick-up-key --rerun-stale``, committed with the change).  A change to meta-training is caught by
``tests/test_golden.py`` (the committed zips are reused here, not retrained).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from cfb_sb3.experiments.runner import ExperimentRunner
from cfb_sb3.experiments.spec import load_spec

RESULTS = Path(__file__).resolve().parents[1] / "results" / "pick-up-key"
ITERATIONS = 2


def _rows(path: Path, n: int) -> list[str]:
    """The header and first ``n`` rows of a run CSV (wall-clock times are in the ``.timing.csv`` beside it)."""
    return path.read_text().splitlines()[: n + 1]


@pytest.mark.skipif(not (RESULTS / "manifest.json").is_file(), reason="no committed main-job results")
def test_the_committed_main_job_runs_start_as_this_code_makes_them(tmp_path):
    spec = load_spec("pick-up-key")
    assert json.loads((RESULTS / "manifest.json").read_text())["spec"] == json.loads(json.dumps(spec.as_dict()))
    spec = spec.replace(adaptation_iterations=ITERATIONS, n_workers=1)
    out = tmp_path / "pick-up-key"
    shutil.copytree(RESULTS / "models", out / "models")  # the committed meta-initialisations, not retrained
    runner = ExperimentRunner(spec, out, progress=False)
    runner.run()
    assert runner.ran and all(j.kind == "adapt" for j in runner.ran)  # every zip kept, every run recomputed
    committed = sorted(p.name for p in (RESULTS / "runs").glob("*.csv") if not p.name.endswith(".timing.csv"))
    assert len(committed) == len(spec.methods) * len(spec.target_tasks) * len(spec.seeds)
    differ = [n for n in committed if _rows(out / "runs" / n, ITERATIONS) != _rows(RESULTS / "runs" / n, ITERATIONS)]
    assert not differ, (
        f"{len(differ)} committed run(s) of {RESULTS} no longer start as this code makes them: {differ}. Regenerate "
        "them on purpose (cfb experiment pick-up-key --rerun-stale) and commit them with the change that explains why"
    )
