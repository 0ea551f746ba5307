"""First-party plugins of harness, installed as the package ``harness_plugins``."""
