"""shoal-agents: learned followers for Shoal — train them against the adaptive SMC baseline,
and score any follower policy with the formation-keeping metrics of the core.

The public names are imported on first use (PEP 562), so ``import shoal_agents`` and the CLI's
start-up (re-run by every spawned dataset worker) stay light. (The implementation module is
``shoal_agents.evaluation``, not ``shoal_agents.evaluate``: importing a submodule of that name
would rebind the package's ``evaluate`` to the module.)

The modules import one another downhill only — every import counts, those inside functions and
the lazy names below too: a module imports modules of lower floors, or of its own floor without
a cycle (``python tests/layers.py --package agents/shoal_agents --check``, whose ``FLOORS`` map
holds these floors):

1. ``version`` (``__version__``, ``versions()``), ``config`` (``read_config``: the trainers'
   TOML files), ``cluster`` (Ray), ``policies`` (``Policy``, ``ActFn``, the analytic
   controllers' names from ``shoal.formation.ANALYTIC``, the baselines, the keys of a saved
   task);
2. ``evaluation``;
3. the dataset's modules, in this order along the floor: ``dataset.episodes``,
   ``dataset.store``, ``dataset.signals``; ``dataset.workers``, ``dataset.minari_view``;
   ``dataset.local``; ``dataset.ray_backend``;
4. ``dataset`` (the package: re-exports its modules' public names);
5. ``bc``, ``rllib``, ``train`` (SB3), ``deploy`` (ONNX export and onnxruntime policies);
6. ``loading`` (``load_policy``: the analytic controllers, the baselines and SB3 models itself,
   BC, RLlib and ONNX policies through ``bc``, ``rllib`` and ``deploy``; policies shipped to
   other nodes);
7. ``leaderboard``, ``sweep``, ``bench`` (Shoal-Bench);
8. ``cli``, and this package's lazy names;
9. ``__main__``."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from shoal_agents.version import __version__

__all__ = ["EvaluationResult", "Policy", "__version__", "evaluate", "load_policy"]

if TYPE_CHECKING:
    from shoal_agents.evaluation import EvaluationResult, evaluate
    from shoal_agents.loading import load_policy
    from shoal_agents.policies import Policy

_LAZY = {"EvaluationResult": "evaluation", "evaluate": "evaluation", "Policy": "policies",
         "load_policy": "loading"}  # fmt: skip


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'shoal_agents' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f"shoal_agents.{module}"), name)
    globals()[name] = value
    return value
