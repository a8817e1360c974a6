"""Motion: rotations, the SMPL skeleton and its files (joints.py, skeleton.py, smpl_file.py), the feature
codecs (codecs/), jerk and transition metrics (metrics.py), and root paths (paths.py, path_features.py)."""
