"""`python -m model_core compose ...` (see cli.py)."""
import sys

from .cli import main

sys.exit(main())
