"""The command line: `python -m model_core compose` (compose.py), the sampling options it shares with the
Blender batch (options.py), and no-clobber output files (safe_output.py). Imports no torch."""
