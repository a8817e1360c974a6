"""`python -m model_core.bench [--quick] [--profile] [--editing]` (see steps.py)."""
from .steps import main

main()
