"""The robot's mind: factor graph, baselines, data association, planner (not built yet)."""
