"""Experiment specifications, read from ``zoo_configs/experiments.yml`` (or any YAML of that shape)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from cfb_sb3.experiments.method_names import METHOD_NAMES
from cfb_sb3.zoo_configs import CONFIG_DIR

__all__ = ["DEFAULT_SPEC_FILE", "LEGACY_FIELDS", "ExperimentSpec", "load_spec", "read_spec_file", "spec_names"]

#: the experiment specs shipped with the package (the repository's zoo_configs/experiments.yml)
DEFAULT_SPEC_FILE = CONFIG_DIR / "experiments.yml"
#: spec fields added after results folders were made, with the value that does what runs did before
#: them: a manifest without the field resumes when the spec holds that value
#: what may train the adaptation runs (``engine:`` in a spec, ``--engine`` on the command line)
ENGINES = ("sb3", "batched")
LEGACY_FIELDS: dict[str, Any] = {"passage_cost": 5.0, "engine": "sb3"}


@dataclass(frozen=True)
class ExperimentSpec:
    """What one experiment runs: meta-learners × target tasks × seeds on one family.

    :param name: experiment name (also the results sub-folder).
    :param env_id: registered Windy MiniGrid id.
    :param methods: method names (see :data:`cfb_sb3.experiments.method_names.METHOD_NAMES`).
    :param target_tasks: target-domain task indices to adapt to.
    :param seeds: seeds; each seed meta-trains every method once and adapts on every task.
    :param meta_iterations: meta-training iterations (paper: 300).
    :param adaptation_iterations: adaptation iterations of ``n_steps`` frames (paper: 4,000).
    :param n_steps: frames per iteration (paper: 512).
    :param n_demo_episodes: demonstration episodes per source task.
    :param confounding: ``"strong"`` or ``"weak"``.
    :param n_workers: parallel worker processes.
    :param method_kwargs: per-method keyword overrides, e.g. ``{"causal_maml": {"inner_lr": 0.1}}``.
    :param bounds: the causal variants' identified set: ``"manski"`` (Eqs. 5–8) or ``"weak"`` (Eqs. 13–14).
    :param alpha: weak-confounding constant α (``bounds="weak"`` only; required there).
    :param beta: weak-confounding constant β (``bounds="weak"`` only; required there).
    :param reward_model: the causal variants' reward model: ``"potential"`` (default), ``"transition"`` or
        ``"manski"`` (Eqs. 7–8, the paper's own).
    :param passage_cost: how many cells a windy passage cell counts as in the env's shaping potential
        (the env's ``passage_cost``; 5 by default, 1 = plain path length): the shaping ablation.
    :param engine: what runs the adaptation: ``"sb3"`` (SB3's ``PPO`` / sb3-contrib's ``RecurrentPPO`` and
        :func:`~cfb_sb3.dpt.dpt_adapt`, one run per job, the reference) or ``"batched"`` (a method's runs of the
        grid at once: :func:`cfb_sb3.batched.adapt_batch` with SB3's PPO maths, :func:`cfb_sb3.batched.adapt_rl2_batch`
        with sb3-contrib's RecurrentPPO maths for RL², :func:`~cfb_sb3.dpt.batched_deployment.dpt_adapt_batch` for
        DPT's in-context deployment, which gives the same rows as ``dpt_adapt``).
    """

    name: str
    env_id: str
    methods: tuple[str, ...] = ("ppo", "causal_maml")
    target_tasks: tuple[int, ...] = (0,)
    seeds: tuple[int, ...] = (0,)
    meta_iterations: int = 40
    adaptation_iterations: int = 60
    n_steps: int = 512
    n_demo_episodes: int = 2000
    confounding: str = "strong"
    n_workers: int = 2
    method_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)
    bounds: str = "manski"
    alpha: float | None = None
    beta: float | None = None
    reward_model: str = "potential"
    passage_cost: float = 5.0
    engine: str = "sb3"

    def __post_init__(self) -> None:
        from windy_minigrid import ENV_IDS

        if self.env_id not in ENV_IDS:
            raise ValueError(f"unknown env_id {self.env_id!r}; expected one of {sorted(ENV_IDS)}")
        unknown = [m for m in self.methods if m not in METHOD_NAMES]
        if unknown:
            raise ValueError(f"unknown methods {unknown}; expected some of {sorted(METHOD_NAMES)}")
        for name in ("meta_iterations", "adaptation_iterations", "n_steps", "n_demo_episodes", "n_workers"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.engine not in ENGINES:
            raise ValueError(f"unknown engine {self.engine!r}; expected one of {list(ENGINES)}")
        if self.confounding not in ("strong", "weak"):
            raise ValueError(f"confounding must be 'strong' or 'weak', got {self.confounding!r}")
        cost = self.passage_cost
        if isinstance(cost, bool) or not isinstance(cost, int | float) or not 1 <= cost < float("inf"):
            raise ValueError(f"passage_cost must be a finite number >= 1, got {cost!r}")
        object.__setattr__(self, "passage_cost", float(cost))
        if not self.target_tasks or not self.seeds:
            raise ValueError("target_tasks and seeds must be non-empty")
        self._check_bounds()
        object.__setattr__(self, "methods", tuple(self.methods))
        object.__setattr__(self, "target_tasks", tuple(int(t) for t in self.target_tasks))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))

    def _check_bounds(self) -> None:
        from cfb_sb3.identification.bounds import REWARD_MODELS

        if self.bounds not in ("manski", "weak", "mechanism"):
            raise ValueError(f"bounds must be 'manski', 'weak' or 'mechanism', got {self.bounds!r}")
        if self.reward_model not in REWARD_MODELS:
            raise ValueError(f"reward_model must be one of {list(REWARD_MODELS)}, got {self.reward_model!r}")
        for name in ("alpha", "beta"):
            value = getattr(self, name)
            if value is None:
                if self.bounds == "weak":
                    raise ValueError(f"bounds='weak' needs {name} (Eqs. 13-14); see docs in zoo_configs/experiments.yml")
                continue
            if self.bounds != "weak":
                raise ValueError(f"{name}={value!r} is given but bounds={self.bounds!r}; set bounds: weak to use it")
            if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 0 or value == float("inf"):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))

    def bounds_kwargs(self) -> dict[str, Any]:
        """The ``build_sources`` arguments of the causal variants."""
        out: dict[str, Any] = {"bounds": self.bounds, "reward_model": self.reward_model}
        if self.bounds == "weak":
            out.update(alpha=self.alpha, beta=self.beta)
        return out

    def env_kwargs(self) -> dict[str, Any]:
        """Constructor arguments of every env the experiment builds (sources, demonstrations, targets)."""
        from windy_minigrid.core import PASSAGE_COST

        out: dict[str, Any] = {"confounding": self.confounding}
        if self.passage_cost != PASSAGE_COST:  # the default stays implicit: same caches and bytes as before
            out["passage_cost"] = self.passage_cost
        return out

    def replace(self, **changes: Any) -> ExperimentSpec:
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def yaml_error(path: str | Path, exc: yaml.YAMLError) -> str:
    """One line for a YAML file that does not parse: ``"<path>, line 3, column 7: could not find expected ':'"``."""
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    where = f", line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    what = "; ".join(str(part) for part in (getattr(exc, "context", None), getattr(exc, "problem", None)) if part)
    opened = getattr(exc, "context_mark", None)
    if opened is not None and mark is not None and opened.line != mark.line:
        what = what.replace(str(exc.context), f"{exc.context} opened on line {opened.line + 1}", 1)
    return f"{path}{where}: not valid YAML: {' '.join((what or str(exc)).split())}"


def read_spec_file(path: str | Path | None = None) -> dict[str, Any]:
    """The experiment table of a spec file (default :data:`DEFAULT_SPEC_FILE`): experiment name -> its keys.

    ``ValueError`` naming the file (and the line) when it is missing, not text, not YAML, or not a mapping.
    """
    path = Path(path) if path is not None else DEFAULT_SPEC_FILE
    if not path.is_file():
        raise ValueError(f"experiment spec file {path} does not exist")
    try:
        table = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except UnicodeDecodeError as exc:
        raise ValueError(f"experiment spec file {path} is not a UTF-8 text file (byte {exc.start}: {exc.reason})") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"experiment spec file {yaml_error(path, exc)}") from None
    if not isinstance(table, dict):
        raise ValueError(f"experiment spec file {path} must map experiment names to specs, got {type(table).__name__}")
    return table


def spec_names(path: str | Path | None = None) -> list[str]:
    """The experiment names of a spec file (default :data:`DEFAULT_SPEC_FILE`), in file order (``default`` left out)."""
    return [str(k) for k in read_spec_file(path) if k != "default"]


def load_spec(name: str, path: str | Path | None = None) -> ExperimentSpec:
    """Read experiment ``name`` from a YAML file (default :data:`DEFAULT_SPEC_FILE`)."""
    path = Path(path) if path is not None else DEFAULT_SPEC_FILE
    table = read_spec_file(path)
    names = [k for k in table if k != "default"]
    if name not in table or name == "default":
        raise ValueError(f"unknown experiment {name!r} in {path}; expected one of {names}")
    if not isinstance(table[name], dict):
        raise ValueError(f"experiment {name!r} in {path} must be a mapping of spec keys, got {table[name]!r}")
    entry = dict(table[name])
    fields = {f.name for f in dataclasses.fields(ExperimentSpec)}
    extra = sorted(set(entry) - fields)
    if extra:
        raise ValueError(f"unknown keys {extra} for experiment {name!r} in {path}; expected some of {sorted(fields)}")
    return ExperimentSpec(name=name, **entry)
