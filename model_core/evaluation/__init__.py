"""Evaluation of a model trained on the procedural corpus (`python -m model_core.evaluate_demo`).

features.py: the motion-feature space and the nearest-neighbour action classifier; transitions.py:
Peak Jerk / Area Under the Jerk over boundary windows; scenarios.py: held-out compositions and the
evaluation's seeds; reference.py: the real corpus data everything is compared with; run.py: sampling
the compositions three ways and the markdown table.
"""
