"""`python -m model_core.evaluation`: the demo model's evaluation (same as `python -m model_core.evaluate_demo`)."""
import sys

from ..evaluate_demo import main

sys.exit(main())
