"""The runner's learning-curve plot draws the tasks' wind-blind optimum on the curves' scale (undiscounted)."""

from __future__ import annotations

import cfb_sb3.experiments.plotting as plotting
from cfb_sb3.experiments.runner import ExperimentRunner
from cfb_sb3.experiments.spec import ExperimentSpec
from cfb_sb3.windy.tasks import compile_task

SPEC = ExperimentSpec(
    name="plot",
    env_id="WindyPickUpKey-v0",
    methods=("ppo",),
    target_tasks=(0, 2),
    seeds=(0,),
    adaptation_iterations=2,
    n_steps=64,
    n_workers=1,
)


def test_the_plot_gets_each_tasks_undiscounted_optimum(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr(plotting, "plot_learning_curves", lambda curves, path, **kw: seen.update(kw))
    ExperimentRunner(SPEC, tmp_path / "grid", progress=False).run()
    expected = {}
    for task in (0, 2):
        cmdp = compile_task("WindyPickUpKey-v0", task, domain="target")
        policy = cmdp.optimal_policy()
        expected[task] = cmdp.evaluate(policy, gamma=1.0)
        assert expected[task] > cmdp.evaluate(policy)  # the curves' scale, not init_diagnostics' discounted one
    assert seen["optimum"] == expected
