"""``cfb train``: meta-train MAML, pretrained PPO or RL² from an rl-zoo style YAML config.

The configs (``zoo_configs/maml.yml``, ``pretrained_ppo.yml``, ``rl2.yml``) are keyed by env id, each
entry merging a ``default:`` anchor, and their keys are named exactly as the arguments of the learner
they configure, so they pass straight through:

==================  ===================================================================================
``--algo``          the entry's keys are
==================  ===================================================================================
``maml``            :class:`cfb_sb3.maml.MAML`'s constructor arguments
``pretrained_ppo``  :func:`cfb_sb3.pretrained_ppo.pretrain.pretrain_ppo`'s arguments (``ppo_kwargs``: SB3 ``PPO``'s)
``rl2``             :class:`cfb_sb3.rl2.RL2`'s arguments and sb3-contrib ``RecurrentPPO``'s (which RL2
                    forwards)
==================  ===================================================================================

plus the keys the zoo also uses, ``n_iterations`` (the zoo's ``n_timesteps``: meta-iterations),
``policy`` and ``policy_kwargs`` (a Python expression string evaluated as the zoo does, with ``nn``
bound to ``torch.nn``), and two of ours: ``variant`` (``causal`` | ``naive``) and ``sources`` (the
keyword arguments of :func:`cfb_sb3.posterior.sources.build_sources`).  An unknown key is a ``ValueError`` that
names it and lists the accepted ones.

``--hyperparams key:value ...`` overrides entries as rl_zoo3's does (the value is evaluated as Python;
here a value that does not evaluate, such as ``variant:naive``, is kept as the string).  Two additions:
a dotted key sets one key of a block (``sources.n_episodes:20``, ``ppo_kwargs.n_epochs:1``), and a dict
given for a block (``sources``, ``ppo_kwargs``) updates it rather than replacing it.

Example::

    cfb train --algo maml --env WindyPickUpKey-v0 --conf-file zoo_configs/maml.yml --variant naive \\
        --n-iterations 50 --seed 1 --hyperparams sources.n_episodes:500 inner_lr:3e-4
"""

from __future__ import annotations

import argparse
import copy
import inspect
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TextIO

import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback

if TYPE_CHECKING:  # the learners load when a run starts (train_from_config's imports), not for --help
    from cfb_sb3.maml import MAML
    from cfb_sb3.pretrained_ppo.algorithm import PretrainedPPO
    from cfb_sb3.rl2 import RL2

__all__ = [
    "ALGOS",
    "accepted_keys",
    "default_conf_file",
    "default_out_path",
    "load_config",
    "parse_hyperparams",
    "train_from_config",
]

#: the algorithms ``cfb train`` meta-trains
ALGOS: tuple[str, ...] = ("maml", "pretrained_ppo", "rl2")
_VARIANTS = ("causal", "naive")
#: keys of ours or the zoo's that are not constructor arguments (``n_iterations`` is pretrain_ppo's own)
_EXTRA_KEYS = ("n_iterations", "policy", "policy_kwargs", "variant", "sources")
#: keys that hold a dict of further arguments (updated, not replaced, by ``--hyperparams``)
_BLOCKS = ("sources", "ppo_kwargs")
#: the only policy each algorithm builds (``None``: any MAML accepts)
_POLICIES: dict[str, str | None] = {"maml": None, "pretrained_ppo": "MlpPolicy", "rl2": "MlpLstmPolicy"}
#: constructor arguments a YAML entry may not set, and why
_RESERVED: dict[str, str] = {
    "tasks": "built from the `sources` block",
    "sources": "the `sources` block holds build_sources' arguments",
    "obs_tables": "built from the `sources` block",
    "seed": "use --seed",
    "env": "the learner builds its own env from `sources`",
    "observation_space": "taken from the observation tables",
    "action_space": "taken from the task models",
    "callback": "not configurable from YAML",
    "return_curve": "not configurable from YAML",
    "success": "not configurable from YAML",
    "progress_bar": "cfb train reports progress itself",
    "_init_setup_model": "internal",
}
#: further reserved keys of one algorithm
_RESERVED_BY_ALGO: dict[str, dict[str, str]] = {
    "rl2": {"n_steps": "RL2 sets it to frames_per_iteration // n_envs"},
}
from cfb_sb3.zoo_configs import CONFIG_DIR as _REPO_CONFIGS  # noqa: E402  (zoo_configs/, shipped with the package)


# ----------------------------------------------------------------------------- accepted keys
def _parameters(fn: Callable[..., Any]) -> list[str]:
    return [
        name
        for name, p in inspect.signature(fn).parameters.items()
        if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and name != "self"
    ]


def _constructor_keys(algo: str) -> set[str]:
    """The constructor arguments an entry of ``algo`` may set."""
    if algo == "maml":
        from cfb_sb3.maml import MAML

        keys = set(_parameters(MAML))
    elif algo == "pretrained_ppo":
        from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo

        keys = set(_parameters(pretrain_ppo))
    elif algo == "rl2":
        from sb3_contrib import RecurrentPPO

        from cfb_sb3.rl2 import RL2

        keys = set(_parameters(RL2)) | (set(_parameters(RecurrentPPO)) - {"policy", "env", "verbose", "device"})
    else:
        raise ValueError(f"unknown algo {algo!r}; expected one of {list(ALGOS)}")
    return keys - set(_RESERVED) - set(_RESERVED_BY_ALGO.get(algo, {})) - {"policy_kwargs", "policy", "n_iterations"}


def accepted_keys(algo: str, block: str | None = None) -> list[str]:
    """The keys a YAML entry of ``algo`` (or its ``block``: ``"sources"``, ``"ppo_kwargs"``) accepts.

    :param algo: one of :data:`ALGOS`.
    :param block: ``None`` for the entry's top level.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; expected one of {list(ALGOS)}")
    if block is None:
        return sorted(_constructor_keys(algo) | set(_EXTRA_KEYS))
    if block == "sources":
        from cfb_sb3.posterior.sources import build_sources

        return sorted(set(_parameters(build_sources)) - {"env_id", "variant", "seed"})
    if block == "ppo_kwargs" and algo == "pretrained_ppo":
        from stable_baselines3 import PPO

        return sorted(set(_parameters(PPO)) - {"policy", "env", "n_steps", "seed", "policy_kwargs", "verbose", "device"})
    raise ValueError(f"{algo} entries have no {block!r} block")


def _check_keys(algo: str, entry: Mapping[str, Any], origin: str) -> None:
    """Raise ``ValueError`` naming every unknown key of ``entry`` (and of its blocks)."""
    if not isinstance(entry, Mapping):
        raise ValueError(f"{origin}: expected a mapping of hyperparameters, got {type(entry).__name__} {entry!r}")
    allowed = accepted_keys(algo)
    bad = sorted(k for k in entry if k not in allowed)
    if bad:
        reserved = {**_RESERVED, **_RESERVED_BY_ALGO.get(algo, {})}
        why = "; ".join(f"{k!r}: {reserved[k]}" for k in bad if k in reserved)
        raise ValueError(f"{origin}: unknown {algo} key(s) {bad}{f' ({why})' if why else ''}; accepted keys: {allowed}")
    for block in _BLOCKS:
        if block not in entry or entry[block] is None:
            continue
        value = entry[block]
        if not isinstance(value, Mapping):
            raise ValueError(f"{origin}: {block!r} must be a mapping, got {type(value).__name__} {value!r}")
        allowed_block = accepted_keys(algo, block)
        bad = sorted(k for k in value if k not in allowed_block)
        if bad:
            raise ValueError(f"{origin}: unknown {block} key(s) {bad}; accepted {block} keys: {allowed_block}")


# ----------------------------------------------------------------------------- config files
def default_conf_file(algo: str) -> Path:
    """``zoo_configs/<algo>.yml`` of this repository."""
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; expected one of {list(ALGOS)}")
    return _REPO_CONFIGS / f"{algo}.yml"


def load_config(algo: str, env_id: str, conf_file: str | Path | None = None) -> dict[str, Any]:
    """The YAML entry of ``env_id`` (with its merged ``default:`` anchor), keys checked against ``algo``.

    ``policy_kwargs`` is returned as written (a string is evaluated by :func:`train_from_config`).

    :param algo: one of :data:`ALGOS`.
    :param env_id: an env id key of the file.
    :param conf_file: the YAML file (default :func:`default_conf_file`).
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; expected one of {list(ALGOS)}")
    path = Path(conf_file) if conf_file is not None else default_conf_file(algo)
    if not path.is_file():
        raise ValueError(f"config file {str(path)!r} does not exist")
    try:
        configs = yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"config file {str(path)!r} is not a UTF-8 text file (byte {exc.start}: {exc.reason})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        where = f", line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        what = "; ".join(str(part) for part in (getattr(exc, "context", None), getattr(exc, "problem", None)) if part)
        opened = getattr(exc, "context_mark", None)
        if opened is not None and mark is not None and opened.line != mark.line:
            what = what.replace(str(exc.context), f"{exc.context} opened on line {opened.line + 1}", 1)
        raise ValueError(f"config file {str(path)!r}{where}: not valid YAML: {' '.join((what or str(exc)).split())}") from None
    if not isinstance(configs, Mapping):
        raise ValueError(f"{str(path)!r} must map env ids to hyperparameters, got {type(configs).__name__}")
    if env_id not in configs:
        envs = sorted(k for k in configs if k != "default")
        raise ValueError(f"env {env_id!r} has no entry in {str(path)!r}; entries: {envs}")
    entry = copy.deepcopy(dict(configs[env_id] or {}))
    _check_keys(algo, entry, f"{path} [{env_id}]")
    return entry


def _eval(text: str) -> Any:
    from cfb_sb3.common.policies import SharedMlpExtractor, get_policy_kwargs

    return eval(
        text, {"nn": th.nn, "th": th, "SharedMlpExtractor": SharedMlpExtractor, "get_policy_kwargs": get_policy_kwargs}
    )


def parse_hyperparams(items: Sequence[str]) -> dict[str, Any]:
    """rl_zoo3's ``--hyperparams`` syntax: ``key:value`` with the value evaluated as Python.

    A value that does not evaluate (``variant:naive``) is kept as the string.

    :param items: e.g. ``["inner_lr:3e-4", "sources.n_episodes:20"]``.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition(":")
        if not sep or not key:
            raise ValueError(f"--hyperparams expects key:value, got {item!r}")
        try:
            out[key] = _eval(text)
        except (NameError, SyntaxError):
            out[key] = text
    return out


def _apply_overrides(entry: dict[str, Any], overrides: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(entry with overrides, overrides nested)``: dotted keys set one key of a block, block dicts update it."""
    nested: dict[str, Any] = {}
    for key, value in overrides.items():
        head, dot, tail = key.partition(".")
        if dot:
            if not tail or "." in tail:
                raise ValueError(f"--hyperparams key {key!r}: expected key or block.key")
            if head not in _BLOCKS:
                raise ValueError(f"--hyperparams key {key!r}: {head!r} is not a block; blocks: {list(_BLOCKS)}")
            nested.setdefault(head, {})[tail] = value
        elif key in _BLOCKS and isinstance(value, Mapping):
            nested.setdefault(key, {}).update(value)
        else:
            nested[key] = value
    merged = dict(entry)
    for key, value in nested.items():
        if key in _BLOCKS and isinstance(value, Mapping):
            merged[key] = {**(merged.get(key) or {}), **value}
        else:
            merged[key] = value
    return merged, nested


# ----------------------------------------------------------------------------- progress
class _Progress(BaseCallback):
    """Prints ``[algo] iteration k/N  frames F  t s elapsed  ETA e s`` about 20 times per run (every iteration if N ≤ 20)."""

    def __init__(self, label: str, n_iterations: int, stream: TextIO | None = None) -> None:
        super().__init__()
        self.label, self.total = label, int(n_iterations)
        self.every = max(1, self.total // 20)
        self.stream = stream
        self.iteration = 0
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self.iteration += 1
        if self.iteration % self.every == 0 or self.iteration == self.total:
            elapsed = time.perf_counter() - self.start
            eta = elapsed / self.iteration * (self.total - self.iteration)
            print(
                f"[{self.label}] iteration {self.iteration}/{self.total}  frames {self.num_timesteps}  "
                f"{elapsed:.1f} s elapsed  ETA {eta:.1f} s",
                file=self.stream or sys.stderr,
                flush=True,
            )


# ----------------------------------------------------------------------------- training
def default_out_path(algo: str, variant: str, env_id: str, seed: int) -> Path:
    """``runs/<algo>_<variant>_<env_id>_seed<seed>.zip`` (relative to the working directory)."""
    return Path("runs") / f"{algo}_{variant}_{env_id}_seed{int(seed)}.zip"


def _check_positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _out_path(out: str | Path | None, algo: str, variant: str, env_id: str, seed: int, overwrite: bool) -> Path:
    """The zip to write (``.zip`` appended); ``ValueError`` if it is a folder, or exists and not ``overwrite``."""
    path = Path(out) if out is not None else default_out_path(algo, variant, env_id, seed)
    if path.suffix != ".zip":
        path = path.with_name(path.name + ".zip")
    if path.is_dir():
        raise ValueError(f"output {str(path)!r} is a folder; give the path of the zip to write")
    if path.exists() and not overwrite:
        raise ValueError(f"output {str(path)!r} exists; pass --force (overwrite=True) to replace it")
    return path


class _Saves(Protocol):
    """A learner that writes itself to a zip (SB3's ``save``)."""

    def save(self, path: str) -> None: ...


def _save(learner: _Saves, out: Path) -> None:
    """Save through a temporary name so a crash never leaves a half-written zip."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.partial.zip")
    learner.save(str(tmp))
    tmp.replace(out)


def train_from_config(
    algo: str,
    env_id: str,
    conf_file: str | Path | None = None,
    *,
    variant: str | None = None,
    n_iterations: int | None = None,
    seed: int = 0,
    hyperparams: Mapping[str, Any] | None = None,
    out: str | Path | None = None,
    torch_threads: int | None = 1,
    progress: bool = True,
    overwrite: bool = False,
) -> tuple[MAML | PretrainedPPO | RL2, Path]:
    """Meta-train ``algo`` on ``env_id``'s source tasks with the hyperparameters of a YAML entry.

    Builds the model sources with :func:`cfb_sb3.posterior.sources.build_sources` (the entry's ``sources`` block,
    ``variant`` and ``seed``), constructs the learner from the entry, trains ``n_iterations``
    meta-iterations and saves the learner in SB3's zip format (a meta-initialisation that
    :func:`cfb_sb3.common.adaptation.adapt` accepts; ``algo="recurrent_ppo"`` for RL²).

    :param algo: ``"maml"``, ``"pretrained_ppo"`` or ``"rl2"``.
    :param env_id: the entry of ``conf_file`` (a Windy MiniGrid id).
    :param conf_file: the YAML config (default ``zoo_configs/<algo>.yml``).
    :param variant: ``"causal"`` or ``"naive"``; overrides the entry's ``variant``.
    :param n_iterations: meta-iterations; overrides the entry's ``n_iterations``.
    :param seed: seed of the demonstrations, the posterior samplers and the learner.
    :param hyperparams: overrides of the entry, as :func:`parse_hyperparams` returns them (dotted keys
        ``block.key`` set one key of ``sources`` or ``ppo_kwargs``).
    :param out: the zip to write (default :func:`default_out_path`); the path gets a ``.zip`` suffix.
    :param torch_threads: torch CPU threads during training (restored afterwards); ``None`` leaves it.
    :param progress: print progress lines to stderr.
    :param overwrite: replace an existing ``out``; without it an existing file is a ``ValueError``, raised
        before any work starts.
    :return: the trained learner (a :class:`~cfb_sb3.maml.MAML`, an SB3 ``PPO`` or an :class:`~cfb_sb3.rl2.RL2`).
    """
    return _train(
        algo,
        env_id,
        conf_file,
        variant=variant,
        n_iterations=n_iterations,
        seed=seed,
        hyperparams=hyperparams,
        out=out,
        torch_threads=torch_threads,
        progress=progress,
        overwrite=overwrite,
    )[0]


def _train(
    algo: str,
    env_id: str,
    conf_file: str | Path | None,
    *,
    variant: str | None,
    n_iterations: int | None,
    seed: int,
    hyperparams: Mapping[str, Any] | None,
    out: str | Path | None,
    torch_threads: int | None,
    progress: bool,
    overwrite: bool = False,
) -> tuple[Any, Path]:
    """:func:`train_from_config`, also returning the path written."""
    from cfb_sb3.posterior.sources import build_sources

    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; expected one of {list(ALGOS)}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    entry = load_config(algo, env_id, conf_file)
    entry, overrides = _apply_overrides(entry, dict(hyperparams or {}))
    _check_keys(algo, overrides, "--hyperparams")
    if variant is not None:
        entry["variant"] = variant
    if n_iterations is not None:
        entry["n_iterations"] = n_iterations
    variant = entry.pop("variant", "causal")
    if variant not in _VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {list(_VARIANTS)}")
    n_iter = _check_positive_int("n_iterations", entry.pop("n_iterations", 300))
    policy = entry.pop("policy", _POLICIES[algo] or "MlpPolicy")
    expected_policy = _POLICIES[algo]
    if expected_policy is not None and policy != expected_policy:
        raise ValueError(f"{algo} builds a {expected_policy!r} policy, got policy={policy!r}")
    if isinstance(entry.get("policy_kwargs"), str):
        text = entry["policy_kwargs"]
        try:
            entry["policy_kwargs"] = _eval(text)
        except Exception as exc:
            raise ValueError(f"policy_kwargs {text!r} does not evaluate to a dict: {exc}") from exc
    if entry.get("policy_kwargs") is not None and not isinstance(entry["policy_kwargs"], Mapping):
        raise ValueError(f"policy_kwargs must be a dict (or a string evaluating to one), got {entry['policy_kwargs']!r}")
    source_kwargs = dict(entry.pop("sources", None) or {})
    out_path = _out_path(out, algo, variant, env_id, seed, overwrite)

    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(_check_positive_int("torch_threads", torch_threads))
    try:
        sources, obs_tables = build_sources(env_id, variant=variant, seed=seed, **source_kwargs)
        callback = _Progress(f"{algo} {variant} {env_id}", n_iter) if progress else None
        learner: Any
        if algo == "maml":
            from cfb_sb3.maml import MAML

            learner = MAML(policy, sources, obs_tables, seed=seed, **entry)
            learner.learn(n_iter, callback=callback)
        elif algo == "pretrained_ppo":
            from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo

            entry.setdefault("torch_threads", torch_threads)
            learner = pretrain_ppo(sources, obs_tables, n_iterations=n_iter, seed=seed, callback=callback, **entry)
        else:
            from cfb_sb3.rl2 import RL2

            learner = RL2(sources, obs_tables, seed=seed, **entry)
            learner.learn(n_iter, callback=callback)
        _save(learner, out_path)
    finally:
        th.set_num_threads(old_threads)
    return learner, out_path


# ----------------------------------------------------------------------------- CLI verb
cli_help = "meta-train one algorithm from an rl-zoo style YAML config"


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cfb train``."""
    parser.add_argument("--algo", required=True, help=f"one of {', '.join(ALGOS)}")
    parser.add_argument("--env", required=True, help="env id: the entry of the config file (e.g. WindyPickUpKey-v0)")
    parser.add_argument("--conf-file", "-conf", default=None, help="YAML config (default: zoo_configs/<algo>.yml)")
    parser.add_argument("--variant", default=None, help="causal | naive (default: the config's `variant`)")
    parser.add_argument("--n-iterations", "-n", type=int, default=None, help="meta-iterations (default: the config's)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the data, samplers and learner")
    parser.add_argument("--out", default=None, help="zip to write (default: runs/<algo>_<variant>_<env>_seed<s>.zip)")
    parser.add_argument(
        "--hyperparams",
        "-params",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="override config keys as rl_zoo3 does (e.g. inner_lr:3e-4 sources.n_episodes:200)",
    )
    parser.add_argument("--torch-threads", type=int, default=1, help="torch CPU threads during training")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--force", action="store_true", help="replace an existing --out zip")


def run_cli(args: argparse.Namespace) -> int:
    """Run ``cfb train``; returns 0, or 2 with a message on stderr for bad input."""
    try:
        _, out_path = _train(
            args.algo,
            args.env,
            args.conf_file,
            variant=args.variant,
            n_iterations=args.n_iterations,
            seed=args.seed,
            hyperparams=parse_hyperparams(args.hyperparams),
            out=args.out,
            torch_threads=args.torch_threads,
            progress=not args.quiet,
            overwrite=args.force,
        )
    except ValueError as exc:
        print(f"cfb train: error: {exc}", file=sys.stderr)
        return 2
    print(f"saved {args.algo} to {out_path}")
    return 0
