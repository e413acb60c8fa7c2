"""One agent's planner: the lazy MILP of Algorithm 5 (fast or exact) and the full encoding."""
from agent.planner import AgentPlanner, PlannerOptions, PlanResult, plan_agent

__all__ = ["AgentPlanner", "PlanResult", "PlannerOptions", "plan_agent"]
