"""The paper's claims as data, for ``bench/claims.py``: which grid, which two methods, which kind of verdict.

:class:`Claim` is one claim; :func:`paper_claims` lists the claims of Figs. 1b, 6a, 6b, 7 and 8 (and the ceiling,
ablation and shaping rows) in the paper's order, :func:`protocol_claims` the ``-paper`` grids', :func:`kind_claims`
those that get every kind of row.  The rules that turn a claim into a verdict are ``bench/claims.py``'s docstring.
"""

from __future__ import annotations

from dataclasses import dataclass

from claims_render import label

FAMILIES = {
    "pick-up-key": ("Fig. 1b", "Pick-Up-Key"),
    "go-to-door": ("Fig. 6a", "Go-To-Door"),
    "go-to-goal": ("Fig. 6b", "Go-To-Goal"),
}


@dataclass(frozen=True)
class Claim:
    """``a`` against ``b`` in ``grid``; ``kind`` is ``"beats"``, ``"comparable"``, ``"narrows"`` (then
    ``strong_grid`` is the strong-confounding grid the weak one's gap is compared with), ``"gap"`` (an
    oracle over the causal learner), ``"describe"`` (no claim: the direction is reported) or ``"fails"`` (``a``, a
    naive learner, ends below ``b``, PPO from scratch: :func:`evaluate_kinds` only).  ``b_grid``, when set, is the
    grid ``b``'s runs come from (``a``'s stay in ``grid``): two grids with the same target tasks and seeds, paired per
    (task, seed) across them, e.g. one method under two kinds of bounds (:func:`bounds_claims`)."""

    figure: str
    statement: str
    grid: str
    a: str
    b: str
    kind: str = "beats"
    strong_grid: str | None = None
    b_grid: str | None = None

    @property
    def grids(self) -> str:
        """The grid, or ``"a_grid vs b_grid"`` for a claim across two grids (``claims.csv``'s ``grid`` column)."""
        return self.grid if self.b_grid is None else f"{self.grid} vs {self.b_grid}"


def family_claims(fam: str, grid: str, suffix: str = "") -> list[Claim]:
    """Figs. 1b / 6a / 6b and 7 a-i's "beats" claims of one family on ``grid`` (``suffix`` ends each statement)."""
    fig, name = FAMILIES[fam]
    return [
        Claim(fig, f"{name}: Causal-MAML adapts faster than MAML{suffix}", grid, "causal_maml", "maml"),
        Claim(fig, f"{name}: Causal-MAML adapts faster than PPO from scratch{suffix}", grid, "causal_maml", "ppo"),
        Claim(
            "Fig. 7 d-f",
            f"{name}: causal pretrained PPO beats pretrained PPO{suffix}",
            grid,
            "causal_pretrained_ppo",
            "pretrained_ppo",
        ),
        Claim(
            "Fig. 7 d-f", f"{name}: causal pretrained PPO beats PPO from scratch{suffix}", grid, "causal_pretrained_ppo", "ppo"
        ),
        Claim("Fig. 7 g-i", f"{name}: Causal-RL² beats RL²{suffix}", grid, "causal_rl2", "rl2"),
        Claim("Fig. 7 g-i", f"{name}: Causal-RL² beats PPO from scratch{suffix}", grid, "causal_rl2", "ppo"),
    ]


#: the naive learners each family's text says "fail to learn" / "fail to discover the correct path" / "are unable
#: to converge" (§4: Fig. 1b names MAML, pretrained PPO and RL²; Fig. 6a the same; Fig. 6b pretrained PPO and RL²,
#: "MAML is able to identify the correct path")
FAILING = {
    "pick-up-key": ("maml", "pretrained_ppo", "rl2"),
    "go-to-door": ("maml", "pretrained_ppo", "rl2"),
    "go-to-goal": ("pretrained_ppo", "rl2"),
}
#: the -paper grids (appendix D's protocol) and the suffix of their statements
PROTOCOL_GRIDS = {
    "pick-up-key-paper": ("pick-up-key", " [paper protocol]"),
    "go-to-door-paper": ("go-to-door", " [paper protocol]"),
    "go-to-goal-paper": ("go-to-goal", " [paper protocol]"),
    "pick-up-key-paper-passage-cost-5": ("pick-up-key", " [paper protocol, passage cost 5]"),
}


def fails_claims(fam: str, grid: str, suffix: str = "") -> list[Claim]:
    """The family's "fails to learn" claims on ``grid``: each naive learner of :data:`FAILING` against PPO."""
    fig, name = FAMILIES[fam]
    return [
        Claim(fig, f"{name}: {label(m)} fails to learn (final success below PPO's){suffix}", grid, m, "ppo", "fails")
        for m in FAILING[fam]
    ]


def dpt_claims(fam: str, grid: str, suffix: str = "") -> list[Claim]:
    """Fig. 7 j-l's two claims of one family on ``grid``."""
    name = FAMILIES[fam][1]
    return [
        Claim("Fig. 7 j-l", f"{name}: Causal-DPT beats DPT{suffix}", grid, "causal_dpt", "dpt"),
        Claim("Fig. 7 j-l", f"{name}: Causal-DPT beats PPO from scratch{suffix}", grid, "causal_dpt", "ppo"),
    ]


def protocol_claims() -> list[Claim]:
    """The claims on the ``-paper`` grids (4,000 iterations): Figs. 1b / 6 / 7 a-l's "beats" claims."""
    out: list[Claim] = []
    for grid, (fam, suffix) in PROTOCOL_GRIDS.items():
        out += family_claims(fam, grid, suffix) + dpt_claims(fam, grid, suffix)
    return out


#: the grids of the bounds comparison (issue "causal worlds, decided"): the same -fig protocol, seeds and target
#: tasks, the causal learners' worlds bounded by the known mechanism (opt-in) or by Manski's bounds (the default)
MECHANISM_GRID, MANSKI_GRID = "pick-up-key-mechanism-fig", "pick-up-key-manski-fig"


def bounds_claims() -> list[Claim]:
    """The mechanism bounds against the Manski bounds on Pick-Up-Key (no claim of the paper: descriptive rows),
    each causal learner paired per (task, seed) across the two grids, and the oracles' ceiling over the mechanism
    rows."""
    mech, manski = MECHANISM_GRID, MANSKI_GRID
    out = []
    for m in ("causal_maml", "causal_pretrained_ppo"):
        name = label(m)
        out += [
            Claim(
                "bounds", f"Pick-Up-Key: {name}, mechanism bounds against Manski bounds", mech, m, m, "describe", b_grid=manski
            ),
            Claim(
                "bounds",
                f"Pick-Up-Key: {name} with the mechanism bounds against PPO from scratch",
                mech,
                m,
                "ppo",
                "describe",
                b_grid=manski,
            ),
        ]
    out += [
        Claim(
            "ceiling",
            "Pick-Up-Key: oracle MAML above Causal-MAML with the mechanism bounds",
            manski,
            "oracle_maml",
            "causal_maml",
            "gap",
            b_grid=mech,
        ),
        Claim(
            "ceiling",
            "Pick-Up-Key: oracle pretrained PPO above causal pretrained PPO with the mechanism bounds",
            manski,
            "oracle_pretrained_ppo",
            "causal_pretrained_ppo",
            "gap",
            b_grid=mech,
        ),
    ]
    return out


def kind_claims() -> list[Claim]:
    """The claims that get every kind of row: the paper's ``beats``/``comparable``/``narrows`` claims, the
    ``-paper`` grids', and the "fails to learn" claims of the ``-fig``, Table 1 and ``-paper`` grids."""
    out = [c for c in paper_claims() + protocol_claims() if c.kind in ("beats", "comparable", "narrows")]
    for fam in FAMILIES:
        out += fails_claims(fam, f"{fam}-fig")
    out += [
        Claim(
            "Fig. 1b (Table 1)",
            "Pick-Up-Key, Table 1's MAML: MAML fails to learn (final success below PPO's)",
            "pick-up-key-fig-table1",
            "maml",
            "ppo",
            "fails",
        ),
    ]
    for grid, (fam, suffix) in PROTOCOL_GRIDS.items():
        out += fails_claims(fam, grid, suffix)
    out += [c for c in bounds_claims() if c.kind == "describe"]
    return out


def paper_claims() -> list[Claim]:
    """The claims, in the paper's order."""
    out: list[Claim] = []
    for fam, (_, name) in FAMILIES.items():
        grid = f"{fam}-fig"
        out += family_claims(fam, grid)
        out += [
            Claim(
                "ceiling",
                f"{name}: oracle pretrained PPO above causal (the bootstrap's gap)",
                grid,
                "oracle_pretrained_ppo",
                "causal_pretrained_ppo",
                "gap",
            ),
            Claim(
                "ceiling",
                f"{name}: oracle MAML above Causal-MAML (the bootstrap's gap)",
                grid,
                "oracle_maml",
                "causal_maml",
                "gap",
            ),
            Claim(
                "ablation",
                f"{name}: pretrained PPO in the posterior mean model against Algorithm 2's draws",
                grid,
                "causal_mean_pretrained_ppo",
                "causal_pretrained_ppo",
                "describe",
            ),
            Claim(
                "ablation",
                f"{name}: pretrained PPO in the posterior mean model against PPO from scratch",
                grid,
                "causal_mean_pretrained_ppo",
                "ppo",
                "describe",
            ),
        ]
    table1 = "pick-up-key-fig-table1"  # Fig. 1b's MAML rows at Table 1's 300 meta-iterations (the -fig: 3,000)
    out += [
        Claim(
            "Fig. 1b (Table 1)",
            "Pick-Up-Key, Table 1's MAML: Causal-MAML adapts faster than MAML",
            table1,
            "causal_maml",
            "maml",
        ),
        Claim(
            "Fig. 1b (Table 1)",
            "Pick-Up-Key, Table 1's MAML: Causal-MAML adapts faster than PPO",
            table1,
            "causal_maml",
            "ppo",
        ),
        Claim(
            "ceiling",
            "Pick-Up-Key, Table 1's MAML: oracle MAML above Causal-MAML",
            table1,
            "oracle_maml",
            "causal_maml",
            "gap",
        ),
    ]
    for fam, (_, name) in FAMILIES.items():
        out += [
            *dpt_claims(fam, f"{fam}-dpt-fig"),
            Claim("ceiling", f"{name}: oracle DPT above Causal-DPT", f"{fam}-dpt-fig", "oracle_dpt", "causal_dpt", "gap"),
        ]
    for fam, (_, name) in FAMILIES.items():
        weak = f"{fam}-weak-fig"
        out += [
            Claim(
                "Fig. 8",
                f"{name}, weak confounding: Causal-MAML comparable to MAML",
                weak,
                "causal_maml",
                "maml",
                "comparable",
            ),
            Claim(
                "Fig. 8",
                f"{name}: the Causal-MAML − MAML gap narrows as confounding weakens",
                weak,
                "causal_maml",
                "maml",
                "narrows",
                f"{fam}-fig",
            ),
            Claim(
                "Fig. 8 (pretrained)",
                f"{name}, weak confounding: causal pretrained PPO comparable to pretrained PPO",
                weak,
                "causal_pretrained_ppo",
                "pretrained_ppo",
                "comparable",
            ),
            Claim(
                "Fig. 8 (pretrained)",
                f"{name}: the causal − naive pretrained PPO gap narrows as confounding weakens",
                weak,
                "causal_pretrained_ppo",
                "pretrained_ppo",
                "narrows",
                f"{fam}-fig",
            ),
        ]
    for cost, grid in ((1, "pick-up-key-passage-cost-1"), (2, "pick-up-key-passage-cost-2"), (5, "pick-up-key-fig")):
        out += [
            Claim(
                "shaping ablation",
                f"Pick-Up-Key, passage cost {cost}: causal pretrained PPO beats pretrained PPO",
                grid,
                "causal_pretrained_ppo",
                "pretrained_ppo",
                "describe",
            ),
            Claim(
                "shaping ablation",
                f"Pick-Up-Key, passage cost {cost}: causal pretrained PPO beats PPO from scratch",
                grid,
                "causal_pretrained_ppo",
                "ppo",
                "describe",
            ),
        ]
    return out
