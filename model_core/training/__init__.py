"""Training FlowMDM: datasets (procedural corpus, Babel, HumanML3D), the BPE training loop, checkpoints."""
