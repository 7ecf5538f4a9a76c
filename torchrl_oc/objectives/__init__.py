"""torchrl_oc.objectives."""
