"""torchrl_oc.metrics."""
