"""torchrl_oc.data."""
