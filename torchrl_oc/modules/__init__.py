"""torchrl_oc.modules."""
