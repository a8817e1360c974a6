"""`python -m model_core compose ...` (see cli/compose.py)."""
import sys

from .cli.compose import main

sys.exit(main())
