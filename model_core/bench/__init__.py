"""`python -m model_core.bench`: the sampler's speed (steps.py) and the cost of editing (editing.py)."""
