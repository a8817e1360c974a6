"""`python -m model_core.evaluate_demo`: the name the README gives `python -m model_core.evaluation`
(the code is evaluation/demo.py)."""
import sys

from .evaluation.demo import main

if __name__ == "__main__":
    sys.exit(main())
