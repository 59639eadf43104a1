"""Bundled MJCF models, one folder per model, installed as ``pneuseal_mj.models``."""
