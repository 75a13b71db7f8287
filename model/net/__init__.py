"""The network: blocks, backbone, neck, heads, the multi-task model and ``build_model``."""
