"""torchrl_oc.transforms."""
