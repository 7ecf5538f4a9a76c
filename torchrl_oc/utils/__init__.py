"""torchrl_oc.utils."""
