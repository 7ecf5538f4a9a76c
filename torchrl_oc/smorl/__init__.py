"""torchrl_oc.smorl."""
