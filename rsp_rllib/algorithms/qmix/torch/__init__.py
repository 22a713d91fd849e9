"""Torch parts of QMIX: the loss (TD(lambda), double Q, mixer) and its learner."""

from rsp_rllib.algorithms.qmix.torch.qmix_torch_learner import (
    QMIXTorchLearner,
    td_lambda_targets,
)

__all__ = ["QMIXTorchLearner", "td_lambda_targets"]
