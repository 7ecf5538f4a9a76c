"""torchrl_oc.cai."""
