"""shoal-agents: learned followers for Shoal — train them against the adaptive SMC baseline,
and score any follower policy with the formation-keeping metrics of the core."""

from shoal_agents.evaluate import EvaluationResult, evaluate
from shoal_agents.policies import Policy, load_policy

__all__ = ["EvaluationResult", "Policy", "evaluate", "load_policy"]
