"""Results that the code still makes: a tiny grid of every method, recomputed and compared byte for byte.

``tests/golden/tiny.yml`` is a grid of all 13 methods on one target task (2 meta-iterations, 3 adaptation
iterations, 200 demonstrations per source task; about 1.5 min on one core).  Its run CSVs and init
diagnostics are committed in ``tests/golden/tiny-all/``.  A change that alters what any method computes
fails here until the golden files are regenerated *on purpose*, with the change's commit saying why::

    python tests/test_golden.py --regenerate

(then regenerate or mark the committed grids under ``results/`` that the change affects).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import pytest

from cfb_sb3.experiments.runner import ExperimentRunner
from cfb_sb3.experiments.spec import load_spec

GOLDEN = Path(__file__).resolve().parent / "golden"
SPEC_FILE = GOLDEN / "tiny.yml"
EXPECTED = GOLDEN / "tiny-all"
COMPARED = ("init_diagnostics.csv",)


def _run(out: Path, methods: tuple[str, ...] | None = None) -> Path:
    spec = load_spec("tiny-all", str(SPEC_FILE))
    if methods is not None:
        spec = spec.replace(methods=methods)
    ExperimentRunner(spec, out, progress=False).run()
    return out


def _outputs(folder: Path, methods: tuple[str, ...] | None = None) -> dict[str, bytes]:
    runs = {p.name: p.read_bytes() for p in sorted((folder / "runs").glob("*.csv")) if not p.name.endswith(".timing.csv")}
    if methods is None:
        runs.update({name: (folder / name).read_bytes() for name in COMPARED})
    else:
        runs = {k: v for k, v in runs.items() if k.split("__")[0] in methods}
    return runs


def _expected(methods: tuple[str, ...] | None = None) -> dict[str, bytes]:
    files = {p.name: p.read_bytes() for p in sorted(EXPECTED.glob("*.csv"))}
    if methods is not None:
        files = {k: v for k, v in files.items() if k.split("__")[0] in methods}
    return files


def _differences(expected: dict[str, bytes], got: dict[str, bytes]) -> list[str]:
    names = sorted(set(expected) | set(got))
    return [n for n in names if expected.get(n) != got.get(n)]


def test_every_method_still_makes_the_golden_results(tmp_path):
    got = _outputs(_run(tmp_path / "tiny"))
    expected = _expected()
    assert len(expected) == 14  # 13 runs + the init diagnostics
    changed = _differences(expected, got)
    assert not changed, (
        f"these results changed: {changed}. If the change is meant, regenerate on purpose "
        "(python tests/test_golden.py --regenerate) and regenerate or mark the affected grids in results/"
    )


def test_a_result_changing_edit_is_caught(tmp_path, monkeypatch):
    """A throwaway change (PPO's adaptation clip range) makes the comparison fail."""
    import cfb_sb3.common.adaptation as adaptation

    changed_kwargs = {**adaptation.TABLE2_PPO_KWARGS, "clip_range": 0.1}
    monkeypatch.setattr(adaptation, "TABLE2_PPO_KWARGS", changed_kwargs)
    methods = ("ppo",)
    got = _outputs(_run(tmp_path / "changed", methods), methods)
    assert _differences(_expected(methods), got) == ["ppo__task0__seed0.csv"]


def regenerate() -> None:
    out = GOLDEN / "_regenerate"
    shutil.rmtree(out, ignore_errors=True)
    _run(out)
    shutil.rmtree(EXPECTED, ignore_errors=True)
    EXPECTED.mkdir()
    for name, data in _outputs(out).items():
        (EXPECTED / name).write_bytes(data)
    shutil.rmtree(out)
    print(f"regenerated {EXPECTED}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--regenerate", action="store_true", help="rewrite tests/golden/tiny-all from this code")
    if parser.parse_args().regenerate:
        regenerate()
    else:
        sys.exit(pytest.main([__file__, "-q"]))
